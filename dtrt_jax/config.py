"""Every configuration of the package as a frozen dataclass; the one place for defaults.

The CLI (tyro) builds these from flags; experiments store ``dataclasses.asdict(cfg)`` beside their results.
Units are SI (m, s, N, kg) unless a field name says otherwise. Each subsystem owns one section below.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any


def to_json(cfg: Any) -> str:
    """A config dataclass (or a plain dict of them) as a stable JSON string."""
    obj = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg
    return json.dumps(obj, sort_keys=True)


def from_dict(cls: type, d: dict) -> Any:
    """Rebuild a (possibly nested) config dataclass from ``dataclasses.asdict`` output.

    Unknown keys are an error naming the key, so a stale or hand-edited config is not silently dropped.
    Lists become tuples (JSON has no tuples; the dataclasses are frozen and hashable).
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(fields)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config field(s) {sorted(unknown)}")
    kwargs = {}
    for name, value in d.items():
        ftype = fields[name].type
        sub = _dataclass_type(ftype)
        if sub is not None and isinstance(value, dict):
            kwargs[name] = from_dict(sub, value)
        elif isinstance(value, list):
            kwargs[name] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def _dataclass_type(ftype: Any) -> type | None:
    if isinstance(ftype, str):
        ftype = globals().get(ftype)
    return ftype if isinstance(ftype, type) and dataclasses.is_dataclass(ftype) else None


# --------------------------------------------------------------------------------------------------------
# data: Traj100k-style generator and windowing (DESIGN §4.1)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Traj100kGeneratorConfig:
    """The Traj100k-style generator (DESIGN §4.1): a kinematic end-effector driven by a noisy P servo.

    Defaults are calibrated so that the reference predictors on the RT protocol land on the targets of the
    data issue (see the README's calibration table for the measured values).
    """

    n: int = 100_000
    """number of trajectories kept (runs that time out are discarded and replaced)"""
    seed: int = 0
    physics_hz: int = 100
    """rate of the Euler integration of the commanded twist"""
    record_hz: int = 20
    """nominal rate of the recorded samples (stored as the file's `frequency`)"""
    substeps: int = 5
    """physics steps per recorded sample (physics_hz / record_hz in an ideal recording)"""
    substep_jitter: int = 5
    """extra physics steps per sample, U{0..jitter}: the original GUI-mode recording inserted a variable
    number of steps between samples"""
    servo_gain: float = 1.0
    """proportional gain of the pose servo, 1/s (twist = gain * pose error)"""
    twist_noise: float = 0.5
    """elementwise multiplicative twist noise: twist *= 1 + twist_noise * U(-1, 1), fresh every sample"""
    twist_lag_s: float = 0.0
    """time constant of a first-order lag on the commanded twist (the arm's velocity loop); 0 = none"""
    lateral_amp: float = 0.0
    """amplitude (m/s) of a smooth low-frequency lateral velocity disturbance, perpendicular-ish to the
    path (the arm's kinematics bend the path slightly)"""
    lateral_hz: float = 0.3
    """frequency scale of that disturbance"""
    max_lin_speed: float = 1.7
    """Franka Panda Cartesian translation limit, m/s"""
    max_ang_speed: float = 2.5
    """Franka Panda Cartesian rotation limit, rad/s"""
    start_mean: tuple[float, float, float] = (0.23, 0.0, 0.51)
    start_std: tuple[float, float, float] = (0.10, 0.19, 0.12)
    cube_x: tuple[float, float] = (0.1, 0.9)
    cube_y: tuple[float, float] = (-0.4, 0.4)
    cube_z: float = 0.02
    """height of the cube centre above the table, m"""
    backoff: float = 0.05
    """pre-grasp distance from the cube along the approach axis, m"""
    stop_l1: float = 0.05
    """stop when the L1 distance to the pre-grasp target is below this, m"""
    max_samples: int = 200
    """discard runs longer than this many recorded samples"""
    chunk: int = 8192
    """trajectories simulated per compiled call (memory bound)"""


@dataclasses.dataclass(frozen=True)
class WindowConfig:
    """The evaluation protocol (DESIGN §4.1, RT's released code)."""

    t_obs: int = 8
    t_fut: int = 12
    stride: int = 2
    """subsample the recording by this factor (20 Hz -> 10 Hz); training uses every offset"""
    test_fraction: float = 0.1
    split_seed: int = 0
    """seed of the by-trajectory train/test split"""


# --------------------------------------------------------------------------------------------------------
# control: DCGT role allocation (DESIGN §6)
# --------------------------------------------------------------------------------------------------------

# --------------------------------------------------------------------------------------------------------
# models: DTRT branches and baselines (DESIGN §5)
# --------------------------------------------------------------------------------------------------------

# --------------------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------------------

# --------------------------------------------------------------------------------------------------------
# sim: MJX UR5 pHRC simulation (DESIGN §7)
# --------------------------------------------------------------------------------------------------------
