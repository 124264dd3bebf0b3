"""The training state: one pytree, updated with ``.replace`` (openpi / Flax style)."""

from __future__ import annotations

import math
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from dtrt_jax import config as C


@flax.struct.dataclass
class TrainState:
    """step: () int32 count of applied updates; params: model parameters; opt_state: optax state.

    There is no key in the state: the key of step s is ``fold_in(key(seed), s)``, so a resumed run draws
    exactly the numbers an uninterrupted one would.
    """

    step: jax.Array
    params: Any
    opt_state: Any


OPTIMIZERS = ("adamw_cosine", "adam_exp", "adam_geometric")


def resolve_optimizer(cfg: C.TrainConfig, model: str | None = None) -> str:
    """The optimiser ``cfg`` names; ``auto`` is the model's published one (adamw_cosine without a model)."""
    name = cfg.optimizer
    if name == "auto":
        from dtrt_jax.models import registry

        name = registry.published_optimizer(model) if model is not None else "adamw_cosine"
    if name not in OPTIMIZERS:
        raise ValueError(f"TrainConfig.optimizer: one of {('auto', *OPTIMIZERS)}, got {cfg.optimizer!r}")
    return name


def make_optimizer(
    cfg: C.TrainConfig, total_steps: int, model: str | None = None
) -> optax.GradientTransformation:
    """The optimiser of ``cfg`` (see ``C.TrainConfig``) for a run of ``total_steps`` steps.

    adamw_cosine: AdamW with linear warm-up then cosine decay to 1% of the peak, after global-norm clipping.
    adam_exp: Adam at ``lr * lr_decay**step`` after element-wise clipping to ±clip_value (PyTorch's
    ``clip_grad_value_`` + ``ExponentialLR`` stepped every iteration, as Robot Trajectron trains).
    adam_geometric: Adam at ``lr * decay_final**min(e / (E_d - 1), 1)`` in epoch e, E_d = decay_fraction
    of the run's epochs (Franceschi's per-epoch ``geomspace(1, 0.05, 30)`` schedule over 50 epochs).
    """
    name = resolve_optimizer(cfg, model)
    if name == "adam_exp":
        schedule = optax.exponential_decay(cfg.lr, transition_steps=1, decay_rate=cfg.lr_decay)
        return optax.chain(optax.clip(cfg.clip_value), optax.adam(schedule))
    if name == "adam_geometric":
        if cfg.epochs < 1 or total_steps < 1:
            raise ValueError(
                f"adam_geometric needs epochs >= 1 and steps >= 1, got {cfg.epochs}, {total_steps}"
            )
        steps_per_epoch = max(total_steps // cfg.epochs, 1)
        n_decay = max(int(round(cfg.decay_fraction * cfg.epochs)), 1)
        log_final = math.log(cfg.decay_final)

        def schedule(step):
            epoch = step // steps_per_epoch
            frac = jnp.minimum(epoch / max(n_decay - 1, 1), 1.0)
            return cfg.lr * jnp.exp(frac * log_final)

        return optax.adam(schedule)
    warmup = min(cfg.warmup_steps, max(total_steps - 1, 0))
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=cfg.lr,
        warmup_steps=warmup,
        decay_steps=max(total_steps, warmup + 1),
        end_value=cfg.lr * 0.01,
    )
    return optax.chain(
        optax.clip_by_global_norm(cfg.clip_norm),
        optax.adamw(schedule, weight_decay=cfg.weight_decay),
    )


def init_state(params: Any, tx: optax.GradientTransformation) -> TrainState:
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params))
