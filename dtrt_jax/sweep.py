"""Vectorised sweeps of DCGT role-allocation settings over closed-loop pHRC episodes (issue 8).

A setting is (α, κ_max, κ_fixed): the slope of κ(‖f_h‖), its smooth bound, or a fixed role (κ_fixed not None,
α and κ_max then unused). Every setting is a `control.dcgt.DCGTParams` whose leaves are traced, so S settings
× m scenes run as **one** batched program: ``jit(vmap(rollout))`` over S·m episodes with the DCGT leaves
carrying the episode axis (MJX physics), or the C MuJoCo runner with the controller vmapped the same way
(`sim.cpu.make_runner(params_axes=...)`). The scenes are the same for every setting (episode keys
``fold_in(key(seed), i)``, as `phrc_eval.scene_keys`), so settings differ only by their role allocation.

    settings = sweep.grid(alphas=(0.1, 0.3, 1.0), kappa_maxes=(0.99, 0.999), fixed=(0.5, 0.9))
    method = methods.make_method("dtrt")
    run = sweep.make_runner(sim_cfg, method, "mjx")
    per = sweep.run_settings(run, method, settings, keys, base_cfg)   # {metric: (S, m)}

Layering: top-level like `phrc_eval` (above `sim/` and `methods`); pure except the runner's physics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax import methods as M
from dtrt_jax import phrc_eval as E
from dtrt_jax.control.dcgt import DCGTParams
from dtrt_jax.sim import rollout, scene


class Setting(NamedTuple):
    """One role-allocation setting: alpha (1/N), kappa_max, kappa_fixed (None: κ from the force)."""

    alpha: float
    kappa_max: float
    kappa_fixed: float | None = None

    @property
    def label(self) -> str:
        if self.kappa_fixed is not None:
            return f"κ fixed {self.kappa_fixed:g}"
        return f"α {self.alpha:g}, κ_max {self.kappa_max:g}"


def grid(
    alphas: Sequence[float], kappa_maxes: Sequence[float], fixed: Sequence[float] = (), base=C.DCGTConfig()
) -> list[Setting]:
    """Every (α, κ_max) pair (force-driven κ), then one setting per fixed κ (at the base α and κ_max)."""
    out = [Setting(float(a), float(k)) for a in alphas for k in kappa_maxes]
    out += [Setting(base.alpha, base.kappa_max, float(f)) for f in fixed]
    for s in out:  # the config's own checks, with the field named
        dataclasses.replace(base, alpha=s.alpha, kappa_max=s.kappa_max, kappa_fixed=s.kappa_fixed)
    if not out:
        raise ValueError("the sweep has no settings: give at least one alpha and kappa_max, or a fixed kappa")
    return out


def settings_params(base: C.DCGTConfig, settings: Sequence[Setting], dtype=jnp.float32) -> DCGTParams:
    """The settings' `DCGTParams` stacked: every leaf (S, ...)."""
    ps = [
        DCGTParams.from_config(
            dataclasses.replace(base, alpha=s.alpha, kappa_max=s.kappa_max, kappa_fixed=s.kappa_fixed), dtype
        )
        for s in settings
    ]
    return jax.tree.map(lambda *x: jnp.stack(x), *ps)


def _dcgt_slot(params) -> str | int:
    """Where the method's `DCGTParams` sit in its params: a NamedTuple field ``dcgt`` (DTRT's runtime) or a
    tuple element (Franceschi's controller)."""
    if hasattr(params, "_fields") and "dcgt" in params._fields:
        return "dcgt"
    if isinstance(params, tuple):
        hits = [i for i, p in enumerate(params) if isinstance(p, DCGTParams)]
        if len(hits) == 1:
            return hits[0]
    raise ValueError(
        f"this method's params ({type(params).__name__}) hold no DCGT parameters to sweep; sweeps cover the "
        "DCGT methods (dtrt, franceschi)"
    )


def with_dcgt(params, dcgt: DCGTParams):
    """``params`` with its DCGT parameters replaced by ``dcgt``, and the matching vmap in_axes (0 on the
    DCGT leaves, None elsewhere)."""
    slot = _dcgt_slot(params)
    none = jax.tree.map(lambda _: None, params)
    zeros = jax.tree.map(lambda _: 0, dcgt)
    if slot == "dcgt":
        return params._replace(dcgt=dcgt), none._replace(dcgt=zeros)
    p, a = list(params), list(none)
    p[slot], a[slot] = dcgt, zeros
    return type(params)(p), type(params)(a)


def make_runner(sim_cfg: C.SimConfig, method: M.Method, backend: str) -> Callable:
    """``run(keys (B,), dcgt (B, ...)) -> numpy Episode``: avoid episodes, episode b with DCGT parameters
    ``dcgt[b]``. ``backend``: "mjx" (one ``jit(vmap(rollout))``) or "cpu" (C MuJoCo, the controller vmapped)."""
    _, axes = with_dcgt(method.params, jax.tree.map(lambda x: x[None], method_dcgt(method)))
    if backend == "cpu":
        from dtrt_jax.sim import cpu as sim_cpu

        inner = sim_cpu.make_runner(sim_cfg, method.controller, params_axes=axes)

        def run(keys, dcgt):
            p, _ = with_dcgt(method.params, dcgt)
            b = keys.shape[0]
            return inner(keys, p, jnp.full((b,), scene.CASE_AVOID, jnp.int32), jnp.ones((b,), bool))

        return run
    if backend != "mjx":
        raise ValueError(f"backend must be 'cpu' or 'mjx', got {backend!r}")
    sim = rollout.make_simulator(sim_cfg, method.controller)
    batched = jax.jit(jax.vmap(sim.rollout, in_axes=(0, axes, 0, 0)))

    def run(keys, dcgt):
        p, _ = with_dcgt(method.params, dcgt)
        b = keys.shape[0]
        ep = batched(keys, p, jnp.full((b,), scene.CASE_AVOID, jnp.int32), jnp.ones((b,), bool))
        return jax.tree.map(np.asarray, ep)

    return run


def method_dcgt(method: M.Method) -> DCGTParams:
    """The method's own (unbatched) DCGT parameters."""
    slot = _dcgt_slot(method.params)
    return method.params.dcgt if slot == "dcgt" else method.params[slot]


def run_settings(
    run: Callable, settings_dcgt: DCGTParams, keys: jax.Array, dt: float
) -> dict[str, np.ndarray]:
    """All S settings (``settings_dcgt``: leaves (S, ...)) on the same m scenes ``keys`` (m,) in one call of
    ``run`` (S·m episodes, setting-major). Returns `phrc_eval.episode_metrics` reshaped to (S, m)."""
    s = jax.tree.leaves(settings_dcgt)[0].shape[0]
    m = keys.shape[0]
    dcgt = jax.tree.map(lambda x: jnp.repeat(x, m, axis=0), settings_dcgt)
    ep = run(keys[jnp.tile(jnp.arange(m), s)], dcgt)
    per = E.episode_metrics(ep, dt)
    return {k: np.asarray(v).reshape(s, m) for k, v in per.items()}


__all__ = ["Setting", "grid", "make_runner", "method_dcgt", "run_settings", "settings_params", "with_dcgt"]
