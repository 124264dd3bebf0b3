"""DTRT (docs/design.md §5.2): two Transformer-CVAE branches behind one interface.

- Robot branch: obstacle-free robot motion; reads the motion features ``[x, ẋ]`` (positions, velocities and
  accelerations) and ignores any extra channels. On Traj100k it is the only branch (no force data).
- Human branch: human-guided motion; reads the motion features plus the extra channels (the human force
  f_h, docs/design.md §4.2).

Each branch is trained on its own data and checkpointed on its own; the role allocation (control/dcgt.py)
blends their predictions Ŷ_r and Ŷ_h with κ from the human force.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dtrt_jax import config as C
from dtrt_jax.models import base, transformer_cvae

ROLES = ("robot", "human")


@dataclasses.dataclass(frozen=True)
class _MotionOnly:
    """Stats restricted to the motion features (the robot branch never reads the force)."""

    in_mean: np.ndarray
    in_std: np.ndarray
    fut_std: np.ndarray
    abs_mean: np.ndarray
    abs_std: np.ndarray


class _MotionHistory:
    """A history view without the extra channels (zero-width ``past_extra``)."""

    def __init__(self, h):
        self._h = h

    def __getattr__(self, name):
        if name == "past_extra":
            return self._h.past_extra[..., :0]
        return getattr(self._h, name)


def make_model(
    cfg: C.DTRTConfig,
    stats: base.StatsLike,
    t_obs: int,
    t_fut: int,
    dt: float,
    compute_dtype: str = "float32",
) -> base.ModelFns:
    """The branch named by ``cfg.role`` as :class:`~dtrt_jax.models.base.ModelFns` (``compute_dtype``: the
    predictions' network dtype, `transformer_cvae.make_model`)."""
    if cfg.role not in ROLES:
        raise ValueError(f"DTRT role must be one of {ROLES}, got {cfg.role!r}")
    n_extra = int(np.asarray(stats.in_mean).shape[0]) - 9
    if cfg.role == "human":
        if n_extra < 1:
            raise ValueError(
                "the human branch needs force channels in the data (extra features); this data has none"
            )
        return transformer_cvae.make_model(cfg.branch, stats, t_obs, t_fut, dt, compute_dtype)
    motion = _MotionOnly(
        in_mean=np.asarray(stats.in_mean)[:9],
        in_std=np.asarray(stats.in_std)[:9],
        fut_std=stats.fut_std,
        abs_mean=stats.abs_mean,
        abs_std=stats.abs_std,
    )
    fns = transformer_cvae.make_model(cfg.branch, motion, t_obs, t_fut, dt, compute_dtype)
    if n_extra == 0:
        return fns
    return base.ModelFns(
        init=lambda key, w: fns.init(key, _MotionHistory(w)),
        loss=lambda p, w, key, step: fns.loss(p, _MotionWindow(w), key, step),
        most_likely=lambda p, h: fns.most_likely(p, _MotionHistory(h)),
        sample=lambda p, h, key, n: fns.sample(p, _MotionHistory(h), key, n),
    )


class _MotionWindow(_MotionHistory):
    pass
