"""Exact distances between capsules (spheres are capsules of zero length), for obstacle clearance.

MJX computes contacts only for the physics; the clearance that the outcomes and metrics report is computed
here from the geoms' poses, independently of contact margins: the distance between two capsules is the
distance between their axis segments minus both radii (negative = penetration).
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS = 1e-12


def segment_distance(p1: jnp.ndarray, q1: jnp.ndarray, p2: jnp.ndarray, q2: jnp.ndarray) -> jnp.ndarray:
    """Distance between segments [p1, q1] and [p2, q2] (each (..., 3)) -> (...).

    Closest points by the clamped parametric solution (Ericson, Real-Time Collision Detection, §5.1.9),
    with degenerate (zero-length) segments handled without division by zero.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = jnp.sum(d1 * d1, -1)
    e = jnp.sum(d2 * d2, -1)
    f = jnp.sum(d2 * r, -1)
    c = jnp.sum(d1 * r, -1)
    b = jnp.sum(d1 * d2, -1)
    a_ok, e_ok = a > _EPS, e > _EPS
    a_s = jnp.where(a_ok, a, 1.0)
    e_s = jnp.where(e_ok, e, 1.0)
    denom = a * e - b * b
    denom_ok = denom > _EPS * jnp.maximum(a * e, _EPS)
    s_gen = jnp.where(denom_ok, jnp.clip((b * f - c * e) / jnp.where(denom_ok, denom, 1.0), 0.0, 1.0), 0.0)
    t_gen = (b * s_gen + f) / e_s
    # t outside [0, 1]: clamp t and recompute s for that end.
    s_gen = jnp.where(t_gen < 0.0, jnp.clip(-c / a_s, 0.0, 1.0), s_gen)
    s_gen = jnp.where(t_gen > 1.0, jnp.clip((b - c) / a_s, 0.0, 1.0), s_gen)
    t_gen = jnp.clip(t_gen, 0.0, 1.0)
    # Degenerate cases: first segment a point, second a point.
    s = jnp.where(a_ok, jnp.where(e_ok, s_gen, jnp.clip(-c / a_s, 0.0, 1.0)), 0.0)
    t = jnp.where(e_ok, jnp.where(a_ok, t_gen, jnp.clip(f / e_s, 0.0, 1.0)), 0.0)
    c1 = p1 + s[..., None] * d1
    c2 = p2 + t[..., None] * d2
    diff = c1 - c2
    # sqrt(x + eps^2) - eps: exact to 1e-9 m, finite gradient at touching axes
    return jnp.sqrt(jnp.sum(diff * diff, -1) + 1e-18) - 1e-9


def capsule_ends(
    pos: jnp.ndarray, mat: jnp.ndarray, half_length: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """MuJoCo capsule (centre (..., 3), rotation (..., 3, 3), half-length (...)) -> axis ends (..., 3) x 2."""
    axis = mat[..., :, 2] * half_length[..., None]
    return pos - axis, pos + axis


def clearance(
    arm_pos: jnp.ndarray,
    arm_mat: jnp.ndarray,
    arm_size: jnp.ndarray,
    obs_pos: jnp.ndarray,
    obs_mat: jnp.ndarray,
    obs_size: jnp.ndarray,
    active: jnp.ndarray,
) -> jnp.ndarray:
    """Smallest surface distance between any arm capsule and any active obstacle capsule, m.

    arm_*: (G, 3), (G, 3, 3), (G, 2) [radius, half-length]; obs_*: (N, 3), (N, 3, 3), (N, 2); active (N,).
    Returns () ; +inf-like (1e3) when no obstacle is active.
    """
    a0, a1 = capsule_ends(arm_pos, arm_mat, arm_size[:, 1])
    o0, o1 = capsule_ends(obs_pos, obs_mat, obs_size[:, 1])
    dist = segment_distance(a0[:, None], a1[:, None], o0[None], o1[None])  # (G, N)
    surf = dist - arm_size[:, None, 0] - obs_size[None, :, 0]
    surf = jnp.where(active[None, :], surf, 1e3)
    return jnp.min(surf) if surf.size else jnp.asarray(1e3, arm_pos.dtype)
