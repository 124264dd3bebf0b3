"""Evaluation metrics (DESIGN §8), pure functions of arrays.

Prediction metrics work in the units of their inputs (metres inside the package); the callers convert to
mm for reporting. Shapes: ``pred`` (..., T, D), ``gt`` (..., T, D).
"""

from __future__ import annotations

import jax.numpy as jnp

# --------------------------------------------------------------------------------------------------------
# trajectory prediction: ADE / FDE
# --------------------------------------------------------------------------------------------------------


def displacement(pred: jnp.ndarray, gt: jnp.ndarray) -> jnp.ndarray:
    """Per-step L2 distance ``||pred_t - gt_t||``: (..., T, D) x (..., T, D) -> (..., T)."""
    return jnp.linalg.norm(pred - gt, axis=-1)


def ade(pred: jnp.ndarray, gt: jnp.ndarray) -> jnp.ndarray:
    """Average displacement error over the horizon: (..., T, D) -> (...)."""
    return displacement(pred, gt).mean(axis=-1)


def fde(pred: jnp.ndarray, gt: jnp.ndarray) -> jnp.ndarray:
    """Final displacement error, the L2 distance at the last step: (..., T, D) -> (...)."""
    return jnp.linalg.norm(pred[..., -1, :] - gt[..., -1, :], axis=-1)


def best_of_n(samples: jnp.ndarray, gt: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """min-ADE and min-FDE over N samples, each minimised independently per window (Trajectron++).

    samples: (B, N, T, D); gt: (B, T, D) -> (min_ade (B,), min_fde (B,)).
    """
    gt = gt[:, None]
    return ade(samples, gt).min(axis=1), fde(samples, gt).min(axis=1)
