"""Model names -> (config class, factory). ``dtrt train --model NAME`` and checkpoints go through here.

A factory is ``make_model(cfg, stats, t_obs, t_fut, dt) -> ModelFns`` (see ``models/base.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from dtrt_jax import config as C
from dtrt_jax.models import base, dtrt_branches
from dtrt_jax.models.baselines import lstm_fc, rt, traj_transformer

MODELS: dict[str, tuple[type, Callable[..., base.ModelFns]]] = {
    "dtrt": (C.DTRTConfig, dtrt_branches.make_model),
    "rt": (C.RTConfig, rt.make_model),
    "lstm_fc": (C.LSTMFCConfig, lstm_fc.make_model),
    "traj_transformer": (C.TrajTransformerConfig, traj_transformer.make_model),
}

PUBLISHED_OPTIMIZER: dict[str, str] = {"rt": "adam_exp", "lstm_fc": "adam_geometric"}
"""The optimiser each model was published with (``TrainConfig.optimizer = "auto"``); others: adamw_cosine."""

EXTRA_EVALS: dict[str, dict[str, tuple[Callable, str]]] = {
    "rt": {
        "min_over_class_means": (
            rt.make_class_means,
            "min ADE / min FDE over the per-class mean rollouts, one per latent class (25 in RT): what RT's "
            "released code reports as best-of-20",
        )
    },
}
"""Extra evaluations a model exposes: label -> (factory like ``make_model`` returning
``(params, history) -> candidates (B, K, T_fut, 3)``, description). Reported as min-ADE/min-FDE over the
candidates, each minimised independently, under the label."""


def published_optimizer(name: str) -> str:
    config_class(name)
    return PUBLISHED_OPTIMIZER.get(name, "adamw_cosine")


def resolve_train_config(name: str, cfg: C.TrainConfig) -> C.TrainConfig:
    """``cfg`` with ``optimizer = "auto"`` replaced by the model's published optimiser (recorded as such)."""
    if cfg.optimizer != "auto":
        return cfg
    return dataclasses.replace(cfg, optimizer=published_optimizer(name))


def build_extras(name: str, cfg, stats: base.StatsLike, t_obs: int, t_fut: int, dt: float) -> dict:
    """label -> (candidates function, description) of the model's extra evaluations (often empty)."""
    return {
        label: (factory(cfg, stats, t_obs, t_fut, dt), desc)
        for label, (factory, desc) in EXTRA_EVALS.get(name, {}).items()
    }


def config_class(name: str) -> type:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name][0]


def build(
    name: str, cfg, stats: base.StatsLike, t_obs: int, t_fut: int, dt: float, compute_dtype: str = "float32"
) -> base.ModelFns:
    """The model's functions; ``compute_dtype`` "bfloat16" (DTRT only): its predictions' network in bfloat16
    (`models.transformer_cvae.make_model`), a named option, never the default."""
    cls, factory = MODELS[name] if name in MODELS else (config_class(name), None)
    if not isinstance(cfg, cls):
        raise ValueError(f"model {name!r} takes a {cls.__name__}, got {type(cfg).__name__}")
    if compute_dtype != "float32":
        if name != "dtrt":
            raise ValueError(f"compute_dtype {compute_dtype!r} is offered for dtrt only, not {name!r}")
        return factory(cfg, stats, t_obs, t_fut, dt, compute_dtype)
    return factory(cfg, stats, t_obs, t_fut, dt)
