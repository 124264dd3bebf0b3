"""Batched pHRC episodes in MJX: `make_rollout(config, controller) -> rollout(key, params) -> Episode`.

One episode is a pure function of (key, controller params, case); ``jax.jit(jax.vmap(rollout))`` runs
thousands. Inside, three nested rates (DESIGN §7):

    50 Hz  predictor period   controller.predict(params, state, obs)          (outer lax.scan)
    100 Hz control tick       sensor -> human -> controller.step -> DLS IK   (middle lax.scan)
    500 Hz physics            joint servos -> mjx.step                        (inner lax.scan)

Inner control (documented choice): joint position servos fed by damped-least-squares differential IK.
Each tick the IK moves the joint command q_c from its previous value towards the commanded end-effector
position (orientation held tool-down), within the joint speed limit; over the five physics steps of the
tick the servo setpoint is interpolated linearly, with a velocity feed-forward: ctrl = q_c(t_j) + (kv/kp)
dq_c/dt, which makes the MuJoCo actuator torque kp (q_c - q) + kv (dq_c/dt - qd). Gravity (arm, sensor and
handle) is compensated through the actuators; servo + gravity torque is clamped to UR's torque limits. The
IK uses the controller's own DH kinematics (`sim/ur5.py`), as a real robot controller does.

The human (`sim/human.py`) updates at 100 Hz and its force is held over the tick (applied at the handle's
centre). The measured force is the FT sensor's reading in the base frame with the handle weight
compensated, plus a per-episode bias and white noise per 100 Hz sample.

Outcomes: goal reached (|x - goal| < tolerance at some tick) and when; clearance = the exact smallest
surface distance between the arm's collision capsules and the active obstacles (`sim/geometry.py`),
evaluated at every physics step; a collision is a physics step with clearance < 0, counted by onsets.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from dtrt_jax.config import SimConfig
from dtrt_jax.sim import geometry, human, mjx_step, ur5
from dtrt_jax.sim import scene as scene_lib
from dtrt_jax.sim.interface import Controller, Observation

_NO_TIME = 1e6  # "never reached" as a finite time (keeps reductions and gradients NaN-free)


class Series(NamedTuple):
    """100 Hz time series of one episode, T = duration * control_hz ticks (batch dims in front if vmapped).

    t (T,) s; x, xd (T, 3) end-effector; f_h (T, 3) measured human force; f_h_true (T, 3) applied force;
    f_r (T, 3) robot effort in the reference model; kappa (T,); x_ref (T, 3) the controller's reference;
    x_cmd (T, 3) commanded position for t + dt; x_h (T, 3) the human's hand target; q, qd (T, 6);
    guiding (T,) bool (a human detour in progress); clearance (T,) m, the minimum over the tick's physics
    steps; contact (T,) bool (any physics step of the tick in contact); aux: the controller's per-tick aux.
    """

    t: jnp.ndarray
    x: jnp.ndarray
    xd: jnp.ndarray
    f_h: jnp.ndarray
    f_h_true: jnp.ndarray
    f_r: jnp.ndarray
    kappa: jnp.ndarray
    x_ref: jnp.ndarray
    x_cmd: jnp.ndarray
    x_h: jnp.ndarray
    q: jnp.ndarray
    qd: jnp.ndarray
    guiding: jnp.ndarray
    clearance: jnp.ndarray
    contact: jnp.ndarray
    aux: Any


def tick_series(obs, cmd, f_true, x_h, guiding, clearance, contact) -> Series:
    """One 100 Hz tick's record from the observation, the controller's command, the applied human force
    f_true (3,) N, the human's hand x_h (3,) m, its guiding label, and the tick's clearance () m / contact."""
    return Series(
        t=obs.t,
        x=obs.x,
        xd=obs.xd,
        f_h=obs.f_h,
        f_h_true=f_true,
        f_r=cmd.f_r,
        kappa=jnp.asarray(cmd.kappa, jnp.float32),
        x_ref=cmd.x_ref,
        x_cmd=cmd.x_cmd,
        x_h=x_h,
        q=obs.q,
        qd=obs.qd,
        guiding=guiding,
        clearance=clearance,
        contact=contact,
        aux=cmd.aux,
    )


class Outcome(NamedTuple):
    """Per-episode results: goal_reached () bool; time_to_goal () s (1e6 if never); final_error () m;
    min_clearance () m (1e3 with no active obstacle); n_collisions () int32 (contact onsets at 500 Hz);
    contact_time () s; collided () bool; success () bool = goal reached and never in contact;
    human_work, human_work_pos () J: int f_h.xd dt with the applied (true) force, signed and its positive
    part (100 Hz rectangle rule); max_human_force () N; guided_time () s (ticks with a detour in progress).
    These need no recorded series, so sweeps and gradients can use them directly."""

    goal_reached: jnp.ndarray
    time_to_goal: jnp.ndarray
    final_error: jnp.ndarray
    min_clearance: jnp.ndarray
    n_collisions: jnp.ndarray
    contact_time: jnp.ndarray
    collided: jnp.ndarray
    success: jnp.ndarray
    human_work: jnp.ndarray
    human_work_pos: jnp.ndarray
    max_human_force: jnp.ndarray
    guided_time: jnp.ndarray


class Episode(NamedTuple):
    scene: scene_lib.Scene
    outcome: Outcome
    series: Series | None


class Simulator(NamedTuple):
    """What `make_simulator` returns. ``rollout(key, params, case=CASE_AVOID, with_human=True) -> Episode``;
    ``simulate(scene, params, key_noise) -> Episode`` for a given scene; ``sample_scene(key, case,
    with_human) -> Scene``. All three are pure and unbatched: jit/vmap them."""

    cfg: SimConfig
    mj_model: mujoco.MjModel
    mjx_model: Any
    index: ur5.ModelIndex
    controller: Controller
    rollout: Callable
    simulate: Callable
    sample_scene: Callable


def _rates(cfg: SimConfig) -> tuple[int, int, int]:
    """(substeps per tick, ticks per predictor period, predictor periods per episode), validated."""
    if abs(cfg.ur5.timestep * cfg.physics_hz - 1.0) > 1e-9:
        raise ValueError(f"UR5Config.timestep={cfg.ur5.timestep} does not match physics_hz={cfg.physics_hz}")
    if cfg.physics_hz % cfg.control_hz or cfg.control_hz % cfg.predictor_hz:
        raise ValueError(
            f"rates must nest: physics_hz={cfg.physics_hz}, control_hz={cfg.control_hz}, "
            f"predictor_hz={cfg.predictor_hz} need integer ratios"
        )
    periods = cfg.duration * cfg.predictor_hz
    if periods < 1 or abs(periods - round(periods)) > 1e-9:
        raise ValueError(f"duration={cfg.duration} s must be a positive multiple of 1/predictor_hz")
    return cfg.physics_hz // cfg.control_hz, cfg.control_hz // cfg.predictor_hz, int(round(periods))


def make_simulator(
    cfg: SimConfig,
    controller: Controller,
    mj_model: mujoco.MjModel | None = None,
    human_model: human.HumanModel | None = None,
) -> Simulator:
    """Build the model (or take ``mj_model``, made by `ur5.make_model`), put it on the default device and
    return the pure episode functions closed over it. ``human_model``: the simulated human (default
    `human.DEFAULT`, the obstacle-avoiding human; e.g. `human.goal_switch(...)`)."""
    human_model = human.DEFAULT if human_model is None else human_model
    n_sub, n_tick, n_period = _rates(cfg)
    mj_model = ur5.make_model(cfg.ur5.n_obstacles, cfg.ur5) if mj_model is None else mj_model
    ix = ur5.ModelIndex(mj_model)
    mx = mjx.put_model(mj_model, impl="jax")
    d_template = mjx.make_data(mx, impl="jax")
    dt_c = 1.0 / cfg.control_hz
    kv_over_kp = jnp.asarray(ix.kv / ix.kp, jnp.float32)
    rot_des = jnp.asarray(ur5.TOOL_DOWN, jnp.float32)
    q_seed = jnp.asarray(ur5.Q_SEED, jnp.float32)
    gravity = jnp.asarray(mj_model.opt.gravity, jnp.float32)
    jnt_lo, jnt_hi = ur5.JOINT_RANGE
    step_limit = cfg.inner.joint_speed_limit * dt_c
    arm_geoms, obs_geoms = ix.arm_geoms, ix.obstacle_geoms
    arm_size = jnp.asarray(mj_model.geom_size[arm_geoms, :2], jnp.float32)
    # the parts of the robot the simulated human watches while passing an obstacle: wrist and tool
    seen = np.array(
        [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ur5.HUMAN_WATCHED_GEOMS]
    )
    seen_size = jnp.asarray(mj_model.geom_size[seen, :2], jnp.float32)
    obs_size = jnp.asarray(mj_model.geom_size[obs_geoms, :2], jnp.float32)
    handle_mass = ix.handle_mass
    fa = ix.force_adr
    n_obs = ix.n_obstacles
    tol = cfg.goal_tolerance
    noise_std = cfg.sensor.noise_std
    frac = jnp.arange(n_sub, dtype=jnp.float32) / n_sub

    def observe(d, t, bias, key):
        q, qd = d.qpos, d.qvel
        x, _, jac = ur5.fk_jacobian(q)
        xd = jac[:3] @ qd
        r_ft = d.site_xmat[ix.ft_site]
        # MuJoCo's force sensor reports the force the handle subtree receives from its parent, in the site
        # frame; the hand's force on the handle is its negative, less the handle's weight.
        f = -(r_ft @ d.sensordata[fa : fa + 3]) - handle_mass * gravity
        f_meas = f + bias + noise_std * jax.random.normal(key, (3,), f.dtype)
        return Observation(jnp.asarray(t, x.dtype), x, xd, f_meas, q, qd)

    def clearance_of(d, active):
        return geometry.clearance(
            d.geom_xpos[arm_geoms],
            d.geom_xmat[arm_geoms],
            arm_size,
            d.geom_xpos[obs_geoms],
            d.geom_xmat[obs_geoms],
            obs_size,
            active,
        )

    def simulate(sc: scene_lib.Scene, params, key_noise: jax.Array) -> Episode:
        task = sc.task
        q0 = ur5.solve_ik(task.start, rot_des, q_seed)
        d = d_template.replace(qpos=q0, ctrl=q0, mocap_pos=sc.obstacles.pos)
        d = mjx_step.forward(mx, d)
        obs0 = observe(d, 0.0, sc.sensor_bias, jax.random.fold_in(key_noise, 0))
        cstate = controller.init(params, task, obs0)
        hstate = human_model.init(n_obs)
        active = sc.obstacles.active
        acc0 = (
            jnp.asarray(1e3, jnp.float32),  # min clearance
            jnp.zeros((), jnp.int32),  # collision onsets
            jnp.zeros((), jnp.int32),  # physics steps in contact
            jnp.zeros((), bool),  # in contact at the previous physics step
            jnp.zeros((), bool),  # goal reached
            jnp.asarray(_NO_TIME, jnp.float32),  # time to goal
            jnp.zeros(4, jnp.float32),  # human work, its positive part, max |f_h|, guided time
        )

        # mjx.step's values with a NaN-free derivative (`sim.mjx_step`), rematerialised in the backward pass
        # (jax.checkpoint): a gradient keeps one state per physics step, not the step's intermediates.
        @jax.checkpoint
        def physics_step(d, ctrl, xfrc):
            return mjx_step.step(mx, d.replace(ctrl=ctrl, xfrc_applied=xfrc))

        def physics(carry, j_frac):
            d, q_c, dq, xfrc, acc = carry
            ctrl = q_c + j_frac * dq + kv_over_kp * dq / dt_c
            d = physics_step(d, ctrl, xfrc)
            # geom poses in d are those of the state the step started from
            clr = clearance_of(d, active)
            min_c, n_col, n_contact, prev, reached, t_goal, human_acc = acc
            contact = clr < 0.0
            acc = (
                jnp.minimum(min_c, clr),
                n_col + (contact & ~prev).astype(jnp.int32),
                n_contact + contact.astype(jnp.int32),
                contact,
                reached,
                t_goal,
                human_acc,
            )
            return (d, q_c, dq, xfrc, acc), clr

        def tick(carry, k):
            d, cstate, hstate, q_c, acc = carry
            t = k.astype(jnp.float32) * dt_c
            obs = observe(d, t, sc.sensor_bias, jax.random.fold_in(key_noise, k))
            e0, e1 = geometry.capsule_ends(d.geom_xpos[seen], d.geom_xmat[seen], seen_size[:, 1])
            parts = human.RobotParts(jnp.stack([e0, e1], 1), seen_size[:, 0])
            hstate, f_true, guiding, x_h = human_model.step(
                sc.human, sc.plan, hstate, task, t, obs.x, obs.xd, dt_c, parts
            )
            f_true = jnp.where(sc.human_active, f_true, 0.0)
            guiding = guiding & sc.human_active
            cstate, cmd = controller.step(params, cstate, obs)
            q_ik = ur5.dls_ik_step(q_c, cmd.x_cmd, rot_des, cfg.inner.ik_damping, cfg.inner.ik_iterations)
            dq = jnp.clip(q_ik - q_c, -step_limit, step_limit)
            dq = jnp.clip(q_c + dq, jnt_lo, jnt_hi) - q_c
            xfrc = jnp.zeros_like(d.xfrc_applied).at[ix.handle_body, :3].set(f_true)
            (d, _, _, _, acc), clr = jax.lax.scan(physics, (d, q_c, dq, xfrc, acc), frac)
            min_c, n_col, n_contact, prev, reached, t_goal, human_acc = acc
            at_goal = jnp.sum((obs.x - task.goal) ** 2) < tol**2
            t_goal = jnp.where(at_goal & ~reached, t, t_goal)
            power = jnp.sum(f_true * obs.xd)
            human_acc = human_acc + jnp.stack(
                [power * dt_c, jnp.maximum(power, 0.0) * dt_c, 0.0, guiding.astype(jnp.float32) * dt_c]
            )
            human_acc = human_acc.at[2].max(jnp.sqrt(jnp.sum(f_true * f_true) + 1e-12))
            acc = (min_c, n_col, n_contact, prev, reached | at_goal, t_goal, human_acc)
            rec = None
            if cfg.record_series:
                rec = tick_series(obs, cmd, f_true, x_h, guiding, jnp.min(clr), jnp.any(clr < 0.0))
            return (d, cstate, hstate, q_c + dq, acc), rec

        def period(carry, p):
            d, cstate, hstate, q_c, acc = carry
            k0 = p * n_tick
            if controller.predict is not None:
                # the same observation the period's first tick will see (same state, same noise key)
                obs = observe(
                    d, k0.astype(jnp.float32) * dt_c, sc.sensor_bias, jax.random.fold_in(key_noise, k0)
                )
                cstate = controller.predict(params, cstate, obs)
            return jax.lax.scan(tick, (d, cstate, hstate, q_c, acc), k0 + jnp.arange(n_tick))

        carry = (d, cstate, hstate, q0, acc0)
        (d, _, _, _, acc), recs = jax.lax.scan(period, carry, jnp.arange(n_period))
        min_c, n_col, n_contact, _, reached, t_goal, human_acc = acc
        x_final, _ = ur5.fk(d.qpos)
        collided = n_col > 0
        outcome = Outcome(
            goal_reached=reached,
            time_to_goal=t_goal,
            final_error=jnp.sqrt(jnp.sum((x_final - task.goal) ** 2) + 1e-18),
            min_clearance=min_c,
            n_collisions=n_col,
            contact_time=n_contact.astype(jnp.float32) / cfg.physics_hz,
            collided=collided,
            success=reached & ~collided,
            human_work=human_acc[0],
            human_work_pos=human_acc[1],
            max_human_force=human_acc[2],
            guided_time=human_acc[3],
        )
        series = None
        if cfg.record_series:
            series = jax.tree.map(lambda a: a.reshape((n_period * n_tick,) + a.shape[2:]), recs)
        return Episode(sc, outcome, series)

    def sample_scene(key, case=scene_lib.CASE_AVOID, with_human=True):
        return scene_lib.sample_scene(key, cfg, case, with_human)

    def rollout(key, params, case=scene_lib.CASE_AVOID, with_human=True) -> Episode:
        key_scene, key_noise = jax.random.split(key)
        return simulate(sample_scene(key_scene, case, with_human), params, key_noise)

    return Simulator(cfg, mj_model, mx, ix, controller, rollout, simulate, sample_scene)


def make_rollout(cfg: SimConfig, controller: Controller) -> Callable:
    """``rollout(key, params, case=CASE_AVOID, with_human=True) -> Episode`` (pure, unbatched)."""
    return make_simulator(cfg, controller).rollout


def batched(sim: Simulator) -> Callable:
    """``jit(vmap(rollout))``: (keys (B,), params shared, case (B,), with_human (B,)) -> Episode (B, ...).

    Experiments and benchmarks build their batches through this one function, so equal configs compile to
    the same program (and hit JAX's persistent compilation cache across processes)."""
    return jax.jit(jax.vmap(sim.rollout, in_axes=(0, None, 0, 0)))


def n_ticks(cfg: SimConfig) -> int:
    """Number of 100 Hz samples in an episode."""
    _, n_tick, n_period = _rates(cfg)
    return n_tick * n_period


def episode_numpy(ep: Episode) -> Episode:
    """Device arrays -> numpy (for the impure shell: saving, plotting)."""
    return jax.tree.map(np.asarray, ep)
