"""The training state: one pytree, updated with ``.replace`` (openpi / Flax style)."""

from __future__ import annotations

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


def make_optimizer(cfg: C.TrainConfig, total_steps: int) -> optax.GradientTransformation:
    """AdamW with linear warm-up then cosine decay to 1% of the peak, after global-norm clipping."""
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
