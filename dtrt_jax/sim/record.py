"""Simulated pHRC recordings: batches of episodes (impedance control + simulated human) -> `data.phrc`.

Episode i of a recording made with ``seed`` is ``rollout(fold_in(key(seed), i), ...)``; the free episodes
come first, then the avoid ones, so a recording is reproducible from (config, seed, counts).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.control import impedance
from dtrt_jax.data import phrc
from dtrt_jax.sim import controllers, rollout, scene


def episode_keys(seed: int, n: int) -> jax.Array:
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


def make_recorder(cfg: C.SimConfig, imp: C.ImpedanceConfig = C.ImpedanceConfig()) -> Callable:
    """``run(keys (B,), case (B,)) -> Episode`` (numpy, batched) with the plain impedance controller."""
    if not cfg.record_series:
        raise ValueError("SimConfig.record_series must be True to record episodes")
    sim = rollout.make_simulator(cfg, controllers.impedance_controller(1.0 / cfg.control_hz))
    params = impedance.params_from_config(imp)
    batched = jax.jit(jax.vmap(sim.rollout, in_axes=(0, None, 0)))

    def run(keys, case):
        return jax.tree.map(np.asarray, batched(keys, params, case))

    return run


def record(
    cfg: C.SimConfig,
    n_free: int,
    n_avoid: int,
    seed: int = 0,
    batch: int = 16,
    trim_s: float = 0.5,
    imp: C.ImpedanceConfig = C.ImpedanceConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> phrc.PHRCRecording:
    """Simulate ``n_free`` free and ``n_avoid`` avoid episodes in batches of ``batch`` (the last batch is
    padded, so one program serves all) and return them as a recording. Each episode is cut ``trim_s`` s after
    it first reaches the goal (``trim_s < 0``: keep the whole episode)."""
    if n_free < 0 or n_avoid < 0 or n_free + n_avoid == 0:
        raise ValueError(f"need a positive number of episodes, got free={n_free}, avoid={n_avoid}")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    n = n_free + n_avoid
    keys = episode_keys(seed, n)
    cases = np.array([scene.CASE_FREE] * n_free + [scene.CASE_AVOID] * n_avoid, np.int32)
    run = make_recorder(cfg, imp)
    parts = []
    for a in range(0, n, batch):
        idx = np.arange(a, a + batch) % n  # pad the last batch by wrapping (results dropped below)
        ep = run(keys[idx], jnp.asarray(cases[idx]))
        keep = min(batch, n - a)
        parts.append(jax.tree.map(lambda v, k=keep: v[:k], ep))
        if progress is not None:
            progress(a + keep, n)
    ep = jax.tree.map(lambda *v: np.concatenate(v, 0), *parts)
    config = {
        "sim": dataclasses.asdict(cfg),
        "impedance": dataclasses.asdict(imp),
        "seed": seed,
        "n_free": n_free,
        "n_avoid": n_avoid,
        "trim_s": trim_s,
        "episode_key": "fold_in(key(seed), index); free episodes first",
    }
    return to_recording(ep, cfg, seed, trim_s, json.dumps(config, sort_keys=True))


def to_recording(
    ep: rollout.Episode, cfg: C.SimConfig, seed: int, trim_s: float, config: str
) -> phrc.PHRCRecording:
    """Batched numpy Episode (E, T, ...) -> PHRCRecording, each episode trimmed after reaching the goal."""
    s, o, sc = ep.series, ep.outcome, ep.scene
    n_t = s.t.shape[1]
    if trim_s >= 0:
        reach_tick = np.round(o.time_to_goal * cfg.control_hz).astype(np.int64)
        lengths = np.where(
            o.goal_reached, np.minimum(reach_tick + int(round(trim_s * cfg.control_hz)) + 1, n_t), n_t
        )
    else:
        lengths = np.full(s.t.shape[0], n_t)
    samples = {
        name: getattr(s, name)
        for name in (
            "t",
            "x",
            "xd",
            "f_h",
            "f_h_true",
            "guiding",
            "f_r",
            "kappa",
            "x_ref",
            "x_cmd",
            "x_h",
            "q",
            "qd",
            "clearance",
        )
    }
    episodes = {
        "seed": np.full(s.t.shape[0], seed, np.int64),
        "with_human": sc.human_active.astype(bool),
        "obstacle_pos": sc.obstacles.pos,
        "obstacle_top": sc.obstacles.top,
        "obstacle_radius": sc.obstacles.radius,
        "obstacle_kind": sc.obstacles.kind.astype(np.int8),
        "human_stiffness": sc.human.stiffness,
        "human_damping": sc.human.damping,
        "human_reaction_time": sc.human.reaction_time,
        "human_reaction_distance": sc.human.reaction_distance,
        "human_clearance": sc.human.clearance,
        "sensor_bias": sc.sensor_bias,
        "goal_reached": o.goal_reached.astype(bool),
        "time_to_goal": np.where(o.goal_reached, o.time_to_goal, -1.0),
        "collided": o.collided.astype(bool),
        "min_clearance": o.min_clearance,
        "n_collisions": o.n_collisions.astype(np.int64),
    }
    scalars = {
        "task_start": np.asarray(cfg.scene.start),
        "task_goal": np.asarray(cfg.scene.goal),
        "task_duration": np.asarray(cfg.scene.nominal_duration),
    }
    return phrc.from_padded(samples, lengths, sc.case, cfg.control_hz, episodes, scalars, config)
