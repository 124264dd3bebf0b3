"""The pHRC episode of `sim/rollout.py` with C MuJoCo physics: for recording and closed-loop runs on a CPU.

MJX on a 2-core CPU runs ~150 physics steps/s (results/bench_sim_cpu.json): one 10 s episode (5,000 steps)
takes half a minute per batch element, so the ~240 episodes a pHRC training set needs would take hours.
C MuJoCo steps the same model ~1000x faster. This module keeps everything that is not physics identical to
`sim/rollout.py` -- the same `sim.interface.Controller`, simulated human (with the watched wrist/tool parts),
force sensor model (FT reading in the base frame, handle weight compensated, per-episode bias, white noise
from the same keys), DLS IK, joint servo setpoints with velocity feed-forward, clearance at every physics
step and the `Outcome` bookkeeping -- jit-compiled for the CPU and batched over episodes, while each
episode's five 500 Hz physics steps per tick run in C (``mujoco.mj_step`` on one ``MjData`` per episode).

Same semantics as MJX: after ``mj_step`` the sensor data and geom poses belong to the state the step started
from (forward, then integrate), the joint state to the new one. Differences: physics in float64 (MJX:
float32) and MuJoCo's C collision/solver code instead of MJX's; `tests/test_sim_cpu.py` compares the two on
a short episode. Episode i with key k_i is the MJX ``rollout(k_i, ...)`` episode (same scene, same noise).

    run = make_runner(cfg, controller)
    ep = run(keys (B,), params, case (B,), with_human (B,))     # numpy Episode, batch first
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from dtrt_jax.config import SimConfig
from dtrt_jax.sim import geometry, human, rollout, ur5
from dtrt_jax.sim import scene as scene_lib
from dtrt_jax.sim.interface import Controller, Observation


def push_force(key: jax.Array, t, duration: float, push_max: float, n_push: int) -> jax.Array:
    """A random disturbance on the handle (3,) N at time t: ``n_push`` raised-cosine bumps, each with an
    amplitude U(0, push_max) N along a uniformly random direction, centre U(0.5, duration − 2) s and width
    U(0.2, 0.6) s. Used in free episodes of training recordings (DART-style noise injection: the impedance
    controller's recovery towards the nominal path shows the robot branch how to return to it)."""
    k_a, k_d, k_c, k_w = jax.random.split(key, 4)
    amp = push_max * jax.random.uniform(k_a, (n_push,))
    d = jax.random.normal(k_d, (n_push, 3))
    d = d / jnp.sqrt(jnp.sum(d * d, -1, keepdims=True) + 1e-12)
    c = jax.random.uniform(k_c, (n_push,), minval=0.5, maxval=max(duration - 2.0, 0.6))
    w = jax.random.uniform(k_w, (n_push,), minval=0.2, maxval=0.6)
    u = jnp.clip((t - c) / w, -1.0, 1.0)
    bump = 0.5 * (1.0 + jnp.cos(jnp.pi * u)) * (jnp.abs(t - c) < w)
    return jnp.sum((amp * bump)[:, None] * d, 0)


def free_start(key: jax.Array, task, lateral: float = 0.05, mean_speed: float = 0.1, lead: float = 0.25):
    """A random partial task towards the same goal, for robot-branch training data: the arm starts at rest at
    p0 = goal + u (start − goal) + U(±lateral) in x and z, u ~ U(0, 1); the reference (minimum jerk to the
    goal at the nominal mean speed, at least 1 s) starts from a point a fraction U(0, lead) of the path
    nearer the goal, so the impedance spring sets the arm moving at once (from rest a minimum-jerk start is
    invisible for a while), and episodes with u < lead start with the reference already at the goal: the
    arm settles onto it. Returns (task, p0 (3,))."""
    k_u, k_o, k_l = jax.random.split(key, 3)
    u = jax.random.uniform(k_u, ())
    off = jax.random.uniform(k_o, (3,), minval=-lateral, maxval=lateral) * jnp.array([1.0, 0.0, 1.0])
    p0 = task.goal + u * (task.start - task.goal) + off
    u_ref = jnp.maximum(u - lead * jax.random.uniform(k_l, ()), 0.0)
    start = task.goal + u_ref * (task.start - task.goal)
    dist = jnp.sqrt(jnp.sum((start - task.goal) ** 2))
    return task._replace(start=start, duration=jnp.maximum(1.0, dist / mean_speed)), p0


def lead_start(key: jax.Array, task, lead: tuple[float, float]):
    """The fixed task with its reference started a fraction U(lead) of the path ahead, for robot-branch
    training data: the arm starts at rest at the task's start, the reference (minimum jerk, the nominal
    duration shortened in proportion) from start + f (goal − start), so the impedance spring sets the arm
    moving at once, as a teach-mode operator who pushes off firmly. Without it the recording rests at the
    start through the slow first second of the minimum-jerk path, and a predictor that sees "at rest at the
    start" cannot tell whether the robot is about to leave. Returns (task, p0 (3,))."""
    f = jax.random.uniform(key, (), minval=lead[0], maxval=lead[1])
    moved = task._replace(start=task.start + f * (task.goal - task.start), duration=task.duration * (1.0 - f))
    return moved, task.start


def make_runner(
    cfg: SimConfig,
    controller: Controller,
    mj_model: mujoco.MjModel | None = None,
    push_max: float = 0.0,
    n_push: int = 2,
    random_free_starts: bool = False,
    params_axes=None,
    start_lead: tuple[float, float] = (0.0, 0.0),
    human_model: human.HumanModel | None = None,
    free_starter: Callable | None = None,
) -> Callable:
    """``run(keys (B,), params, case (B,) int, with_human (B,) bool) -> rollout.Episode`` (numpy arrays with
    a leading batch axis; ``series`` when ``cfg.record_series``). ``params`` is shared by the batch.

    ``push_max`` > 0 adds `push_force` disturbances to the applied handle force of episodes without an
    active human (free episodes), keyed by the episode's noise key; they enter the sensor like a hand.
    ``random_free_starts``: free episodes start from `free_start` (partial tasks to the same goal) -- for
    robot-branch training data that shows the way to the goal from anywhere near the path.
    ``start_lead`` = (lo, hi) with hi > 0 (and not ``random_free_starts``): free episodes run the fixed task
    with the reference started U(lo, hi) of the path ahead (`lead_start`), so they leave the start at once.

    ``params_axes``: the ``jax.vmap`` in_axes of ``params`` (default None: shared by the batch; e.g. a pytree
    with 0 on the leaves that carry a leading episode axis, for a sweep with per-episode settings).
    ``free_starter(key, task) -> (task, p0 (3,))``: how free episodes start (overrides ``random_free_starts``
    and ``start_lead``; e.g. a random phase on a drawing task's circle).
    ``human_model``: the simulated human (default `human.DEFAULT`, the obstacle-avoiding one; e.g.
    `human.goal_switch(...)`)."""
    human_model = human.DEFAULT if human_model is None else human_model
    n_sub, n_tick, n_period = rollout._rates(cfg)
    m = ur5.make_model(cfg.ur5.n_obstacles, cfg.ur5) if mj_model is None else mj_model
    ix = ur5.ModelIndex(m)
    dt_c = 1.0 / cfg.control_hz
    kv_over_kp = np.asarray(ix.kv / ix.kp, np.float64)
    rot_des = jnp.asarray(ur5.TOOL_DOWN, jnp.float32)
    q_seed = jnp.asarray(ur5.Q_SEED, jnp.float32)
    gravity = jnp.asarray(m.opt.gravity, jnp.float32)
    jnt_lo, jnt_hi = ur5.JOINT_RANGE
    step_limit = cfg.inner.joint_speed_limit * dt_c
    arm_geoms, obs_geoms = ix.arm_geoms, ix.obstacle_geoms
    arm_size = jnp.asarray(m.geom_size[arm_geoms, :2], jnp.float32)
    seen = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ur5.HUMAN_WATCHED_GEOMS])
    seen_size = jnp.asarray(m.geom_size[seen, :2], jnp.float32)
    obs_size = jnp.asarray(m.geom_size[obs_geoms, :2], jnp.float32)
    handle_mass = ix.handle_mass
    fa = ix.force_adr
    tol = cfg.goal_tolerance
    noise_std = cfg.sensor.noise_std
    frac = np.arange(n_sub, dtype=np.float64) / n_sub
    n_ticks = n_tick * n_period
    cpu = jax.devices("cpu")[0]

    def observe(q, qd, f_sensor, r_ft, t, bias, key):
        x, _, jac = ur5.fk_jacobian(q)
        xd = jac[:3] @ qd
        f = -(r_ft @ f_sensor) - handle_mass * gravity
        f_meas = f + bias + noise_std * jax.random.normal(key, (3,), f.dtype)
        return Observation(jnp.asarray(t, x.dtype), x, xd, f_meas, q, qd)

    def start(p):
        return ur5.solve_ik(p, rot_des, q_seed)

    def init(sc, params, key_noise, q, qd, f_sensor, r_ft):
        obs0 = observe(q, qd, f_sensor, r_ft, 0.0, sc.sensor_bias, jax.random.fold_in(key_noise, 0))
        return controller.init(params, sc.task, obs0), human_model.init(ix.n_obstacles)

    def predict(sc, params, cstate, key_noise, k, q, qd, f_sensor, r_ft):
        t = k.astype(jnp.float32) * dt_c
        obs = observe(q, qd, f_sensor, r_ft, t, sc.sensor_bias, jax.random.fold_in(key_noise, k))
        return controller.predict(params, cstate, obs)

    def tick(sc, params, cstate, hstate, q_c, key_noise, k, q, qd, f_sensor, r_ft, seen_pos, seen_mat):
        t = k.astype(jnp.float32) * dt_c
        obs = observe(q, qd, f_sensor, r_ft, t, sc.sensor_bias, jax.random.fold_in(key_noise, k))
        e0, e1 = geometry.capsule_ends(seen_pos, seen_mat, seen_size[:, 1])
        parts = human.RobotParts(jnp.stack([e0, e1], 1), seen_size[:, 0])
        hstate, f_true, guiding, x_h = human_model.step(
            sc.human, sc.plan, hstate, sc.task, t, obs.x, obs.xd, dt_c, parts
        )
        f_true = jnp.where(sc.human_active, f_true, 0.0)
        if push_max > 0:
            push = push_force(jax.random.fold_in(key_noise, 2**31 - 1), t, cfg.duration, push_max, n_push)
            f_true = jnp.where(sc.human_active, f_true, push)
        guiding = guiding & sc.human_active
        cstate, cmd = controller.step(params, cstate, obs)
        q_ik = ur5.dls_ik_step(q_c, cmd.x_cmd, rot_des, cfg.inner.ik_damping, cfg.inner.ik_iterations)
        dq = jnp.clip(q_ik - q_c, -step_limit, step_limit)
        dq = jnp.clip(q_c + dq, jnt_lo, jnt_hi) - q_c
        at_goal = jnp.sum((obs.x - sc.task.goal) ** 2) < tol**2
        # clearance and contact are filled in from the physics steps
        rec = rollout.tick_series(
            obs, cmd, f_true, x_h, guiding, jnp.zeros((), jnp.float32), jnp.zeros((), bool)
        )
        return cstate, hstate, q_c, dq, f_true, at_goal, rec

    def clearances(arm_pos, arm_mat, obs_pos, obs_mat, active):
        """(n_sub, ...) poses -> (n_sub,) clearance at each physics step."""
        return jax.vmap(
            lambda ap, am, op, om: geometry.clearance(ap, am, arm_size, op, om, obs_size, active)
        )(arm_pos, arm_mat, obs_pos, obs_mat)

    with jax.default_device(cpu):
        sample_b = jax.jit(jax.vmap(lambda k, c, w: scene_lib.sample_scene(k, cfg, c, w)))
        start_b = jax.jit(jax.vmap(start))
        pa = params_axes
        init_b = jax.jit(jax.vmap(init, in_axes=(0, pa, 0, 0, 0, 0, 0)))
        predict_b = (
            None
            if controller.predict is None
            else jax.jit(jax.vmap(predict, in_axes=(0, pa, 0, 0, None, 0, 0, 0, 0)))
        )
        tick_b = jax.jit(jax.vmap(tick, in_axes=(0, pa, 0, 0, 0, 0, None, 0, 0, 0, 0, 0, 0)))
        clear_b = jax.jit(jax.vmap(clearances))
        fk_b = jax.jit(jax.vmap(lambda q: ur5.fk(q)[0]))

    def run(keys, params, case, with_human):
        keys = jnp.asarray(keys)
        B = keys.shape[0]
        with jax.default_device(cpu):
            split = jax.vmap(jax.random.split)(keys)  # as rollout.rollout: (scene key, noise key)
            k_scene, k_noise = split[:, 0], split[:, 1]
            sc = sample_b(k_scene, jnp.asarray(case, jnp.int32), jnp.asarray(with_human, bool))
            q0 = np.asarray(start_b(sc.task.start), np.float64)
            if free_starter is not None or random_free_starts or start_lead[1] > 0:
                if free_starter is not None:
                    starter = free_starter
                elif random_free_starts:
                    starter = free_start
                else:
                    starter = lambda k, t: lead_start(k, t, start_lead)  # noqa: E731
                moved, p0 = jax.vmap(lambda k, t: starter(jax.random.fold_in(k, 2**31 - 2), t))(
                    k_noise, sc.task
                )
                free = ~np.asarray(sc.human_active)
                sel = lambda a, b: jnp.where(free.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
                sc = sc._replace(task=jax.tree.map(sel, moved, sc.task))
                q0 = np.where(free[:, None], np.asarray(start_b(p0), np.float64), q0)
            mocap = np.asarray(sc.obstacles.pos, np.float64)
            active = sc.obstacles.active
            datas = []
            for b in range(B):
                d = mujoco.MjData(m)
                d.qpos[:] = q0[b]
                d.ctrl[:] = q0[b]
                d.mocap_pos[:] = mocap[b]
                mujoco.mj_forward(m, d)
                datas.append(d)

            def sense():
                q = np.stack([d.qpos for d in datas]).astype(np.float32)
                qd = np.stack([d.qvel for d in datas]).astype(np.float32)
                f = np.stack([d.sensordata[fa : fa + 3] for d in datas]).astype(np.float32)
                r = np.stack([d.site_xmat[ix.ft_site].reshape(3, 3) for d in datas]).astype(np.float32)
                return q, qd, f, r

            q, qd, f, r = sense()
            cstate, hstate = init_b(sc, params, k_noise, q, qd, f, r)
            q_c = q0.astype(np.float32)
            min_c = np.full(B, 1e3)
            n_col = np.zeros(B, np.int64)
            n_contact = np.zeros(B, np.int64)
            prev = np.zeros(B, bool)
            reached = np.zeros(B, bool)
            t_goal = np.full(B, rollout._NO_TIME)
            work = np.zeros(B)
            work_pos = np.zeros(B)
            f_max = np.zeros(B)
            guided = np.zeros(B)
            recs = []
            arm_pos = np.empty((B, n_sub, len(arm_geoms), 3))
            arm_mat = np.empty((B, n_sub, len(arm_geoms), 9))
            ob_pos = np.empty((B, n_sub, len(obs_geoms), 3))
            ob_mat = np.empty((B, n_sub, len(obs_geoms), 9))
            for k in range(n_ticks):
                q, qd, f, r = sense()
                if predict_b is not None and k % n_tick == 0:
                    cstate = predict_b(sc, params, cstate, k_noise, jnp.asarray(k), q, qd, f, r)
                seen_pos = np.stack([d.geom_xpos[seen] for d in datas]).astype(np.float32)
                seen_mat = (
                    np.stack([d.geom_xmat[seen] for d in datas]).reshape(B, -1, 3, 3).astype(np.float32)
                )
                cstate, hstate, q_c_j, dq, f_true, at_goal, rec = tick_b(
                    sc, params, cstate, hstate, q_c, k_noise, jnp.asarray(k), q, qd, f, r, seen_pos, seen_mat
                )
                q_c_n, dq_n, f_true_n = (np.asarray(a, np.float64) for a in (q_c_j, dq, f_true))
                for b, d in enumerate(datas):
                    d.xfrc_applied[:] = 0.0
                    d.xfrc_applied[ix.handle_body, :3] = f_true_n[b]
                    for j in range(n_sub):
                        d.ctrl[:] = q_c_n[b] + frac[j] * dq_n[b] + kv_over_kp * dq_n[b] / dt_c
                        mujoco.mj_step(m, d)
                        arm_pos[b, j] = d.geom_xpos[arm_geoms]
                        arm_mat[b, j] = d.geom_xmat[arm_geoms]
                        ob_pos[b, j] = d.geom_xpos[obs_geoms]
                        ob_mat[b, j] = d.geom_xmat[obs_geoms]
                clr = np.asarray(
                    clear_b(
                        arm_pos.astype(np.float32),
                        arm_mat.reshape(B, n_sub, -1, 3, 3).astype(np.float32),
                        ob_pos.astype(np.float32),
                        ob_mat.reshape(B, n_sub, -1, 3, 3).astype(np.float32),
                        active,
                    )
                )  # (B, n_sub)
                contact = clr < 0.0
                onsets = contact & ~np.concatenate([prev[:, None], contact[:, :-1]], 1)
                n_col += onsets.sum(1)
                n_contact += contact.sum(1)
                prev = contact[:, -1]
                min_c = np.minimum(min_c, clr.min(1))
                at_goal = np.asarray(at_goal)
                t = k * dt_c
                t_goal = np.where(at_goal & ~reached, np.float32(t), t_goal)
                reached |= at_goal
                xd_obs = np.asarray(rec.xd, np.float64)
                power = np.sum(f_true_n * xd_obs, 1)
                work += power * dt_c
                work_pos += np.maximum(power, 0.0) * dt_c
                guided += np.asarray(rec.guiding, np.float64) * dt_c
                f_max = np.maximum(f_max, np.sqrt(np.sum(f_true_n**2, 1) + 1e-12))
                q_c = np.asarray(q_c_j) + np.asarray(dq)
                if cfg.record_series:
                    rec = rec._replace(clearance=clr.min(1).astype(np.float32), contact=contact.any(1))
                    recs.append(jax.tree.map(np.asarray, rec))
            q_final = np.stack([d.qpos for d in datas]).astype(np.float32)
            x_final = np.asarray(fk_b(q_final))
            goal = np.asarray(sc.task.goal)
            collided = n_col > 0
            outcome = rollout.Outcome(
                goal_reached=reached,
                time_to_goal=t_goal.astype(np.float32),
                final_error=np.sqrt(np.sum((x_final - goal) ** 2, 1) + 1e-18).astype(np.float32),
                min_clearance=min_c.astype(np.float32),
                n_collisions=n_col.astype(np.int32),
                contact_time=(n_contact / cfg.physics_hz).astype(np.float32),
                collided=collided,
                success=reached & ~collided,
                human_work=work.astype(np.float32),
                human_work_pos=work_pos.astype(np.float32),
                max_human_force=f_max.astype(np.float32),
                guided_time=guided.astype(np.float32),
            )
            series = None
            if cfg.record_series:
                series = jax.tree.map(lambda *a: np.stack(a, 1), *recs)
            return rollout.Episode(jax.tree.map(np.asarray, sc), outcome, series)

    return run


def record(
    cfg: SimConfig,
    n_free: int,
    n_avoid: int,
    seed: int = 0,
    batch: int = 64,
    trim_s: float = 0.5,
    controller: Controller | None = None,
    params=None,
    config_extra: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
    push_max: float = 0.0,
    random_free_starts: bool = False,
    first_index: int = 0,
    start_lead: tuple[float, float] = (0.0, 0.0),
    human_model: human.HumanModel | None = None,
    free_starter: Callable | None = None,
):
    """`sim.record.record` with C MuJoCo physics: ``n_free`` free then ``n_avoid`` avoid episodes (episode i
    has key ``fold_in(key(seed), i)``, the MJX recorder's episodes), as a `data.phrc.PHRCRecording`.

    ``controller``/``params``: default the plain impedance controller with `ImpedanceConfig()` (the
    recordings' controller); pass another (e.g. DTRT under DCGT) to record closed-loop episodes.
    ``first_index``: the episodes are those of index first_index.. of the seed (a recording's continuation).
    ``push_max``, ``random_free_starts``, ``start_lead``: see `make_runner` (free episodes only);
    ``human_model``, ``free_starter``: see `make_runner` (record what they are in ``config_extra``)."""
    import dataclasses
    import json

    from dtrt_jax import config as C
    from dtrt_jax.control import impedance
    from dtrt_jax.sim import controllers
    from dtrt_jax.sim import record as record_lib

    if n_free < 0 or n_avoid < 0 or n_free + n_avoid == 0:
        raise ValueError(f"need a positive number of episodes, got free={n_free}, avoid={n_avoid}")
    if not cfg.record_series:
        raise ValueError("SimConfig.record_series must be True to record episodes")
    if controller is None:
        controller = controllers.impedance_controller(1.0 / cfg.control_hz)
        params = impedance.params_from_config(C.ImpedanceConfig())
        ctrl_name = {"impedance": dataclasses.asdict(C.ImpedanceConfig())}
    else:
        ctrl_name = {"controller": "custom"}
    n = n_free + n_avoid
    keys = record_lib.episode_keys(seed, first_index + n)[first_index:]
    cases = np.array([scene_lib.CASE_FREE] * n_free + [scene_lib.CASE_AVOID] * n_avoid, np.int32)
    if not 0.0 <= start_lead[0] <= start_lead[1] < 1.0:
        raise ValueError(f"start_lead must be 0 <= lo <= hi < 1 (fractions of the path), got {start_lead}")
    run = make_runner(
        cfg,
        controller,
        push_max=push_max,
        random_free_starts=random_free_starts,
        start_lead=start_lead,
        human_model=human_model,
        free_starter=free_starter,
    )
    parts = []
    for a in range(0, n, batch):
        idx = np.arange(a, min(a + batch, n))
        parts.append(run(keys[idx], params, cases[idx], np.ones(len(idx), bool)))
        if progress is not None:
            progress(int(idx[-1]) + 1, n)
    ep = jax.tree.map(lambda *v: np.concatenate(v, 0), *parts)
    config = {
        "sim": dataclasses.asdict(cfg),
        **ctrl_name,
        **(config_extra or {}),
        "physics": "C MuJoCo (sim/cpu.py)",
        "seed": seed,
        "first_index": first_index,
        "n_free": n_free,
        "n_avoid": n_avoid,
        "trim_s": trim_s,
        "free_push_max_N": push_max,
        "random_free_starts": random_free_starts,
        **({"start_lead": list(start_lead)} if start_lead[1] > 0 else {}),
        "episode_key": "fold_in(key(seed), index); free episodes first",
    }
    return record_lib.to_recording(ep, cfg, seed, trim_s, json.dumps(config, sort_keys=True))
