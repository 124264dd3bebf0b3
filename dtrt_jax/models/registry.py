"""Model names -> (config class, factory). ``dtrt train --model NAME`` and checkpoints go through here.

A factory is ``make_model(cfg, stats, t_obs, t_fut, dt) -> ModelFns`` (see ``models/base.py``).
"""

from __future__ import annotations

from collections.abc import Callable

from dtrt_jax import config as C
from dtrt_jax.models import base, dtrt

MODELS: dict[str, tuple[type, Callable[..., base.ModelFns]]] = {
    "dtrt": (C.DTRTConfig, dtrt.make_model),
}


def config_class(name: str) -> type:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name][0]


def build(name: str, cfg, stats: base.StatsLike, t_obs: int, t_fut: int, dt: float) -> base.ModelFns:
    cls, factory = MODELS[name] if name in MODELS else (config_class(name), None)
    if not isinstance(cfg, cls):
        raise ValueError(f"model {name!r} takes a {cls.__name__}, got {type(cfg).__name__}")
    return factory(cfg, stats, t_obs, t_fut, dt)
