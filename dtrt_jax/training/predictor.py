"""`dtrt_jax.load_predictor`: a trained checkpoint as an object that takes raw positions.

    pred = dtrt_jax.load_predictor("checkpoints/dtrt_traj100k")
    future = pred.most_likely(positions)             # (T_obs.., 3) -> (T_fut, 3), metres, absolute
    samples = pred.sample(positions, jax.random.key(0), 20)   # -> (20, T_fut, 3)

Positions are absolute end-effector positions in metres sampled at the model's rate (``pred.rate_hz``),
oldest first; a leading batch axis is optional. Float64 positions whose motion the cast to float32 would
erase (millimetre steps 1e6 m away) are refused. The predictor derives the features itself exactly as in
training (causal backward differences, positions relative to the last observation). Pass at least
``t_obs`` samples; with ``t_obs + 2`` or more the first velocities and accelerations are exact, with fewer
the first sample is repeated before the history (the at-rest convention of sequence starts).

The two calls are compiled with the checkpoint's parameters closed over as constants: a call passes only
its inputs, not one buffer per parameter array, which is most of a batch-1 call's dispatch cost
(``experiments/bench_predict.py``: ``most_likely_b1`` vs ``most_likely_b1_baked``), and the checked inputs go
to the compiled call as numpy arrays, copied to the device in the call's own dispatch rather than by one
``jnp.asarray`` each. ``pred.params`` is read once, at construction; load the checkpoint again for other
weights.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.data import fields, windows
from dtrt_jax.models import registry, transformer_cvae
from dtrt_jax.training import checkpoint


def build_from_meta(meta: dict, compute_dtype: str = "float32"):
    """(ModelFns, model config, window config, stats) of a checkpoint's meta.json (``compute_dtype``: the
    predictions' network dtype, `models.registry.build`)."""
    name = meta["model"]
    model_cfg = C.from_dict(registry.config_class(name), meta["model_config"], "model_config")
    wcfg = C.from_dict(C.WindowConfig, meta["window_config"], "window_config")
    stats = windows.stats_from_json(meta["stats"])
    fns = registry.build(name, model_cfg, stats, wcfg.t_obs, wcfg.t_fut, float(meta["dt"]), compute_dtype)
    return fns, model_cfg, wcfg, stats


def dummy_history(t_obs: int, n_extra: int, batch: int = 2) -> windows.Windows:
    """Zero windows of the right shapes, to build parameter structures (t_fut is unused by ``init``)."""
    z = jnp.zeros((batch, t_obs, 3), jnp.float32)
    return windows.Windows(
        z, z, z, z[:, :1], z[:, :1], z[:, 0], jnp.zeros((batch, t_obs, n_extra), jnp.float32)
    )


def load_params(directory: str | os.PathLike, compute_dtype: str = "float32"):
    """(ModelFns, params, meta) of a checkpoint's best parameters (``compute_dtype``: `build_from_meta`)."""
    transformer_cvae.compute_dtype(compute_dtype)  # a bad name is the caller's error, not the checkpoint's
    meta = checkpoint.read_meta(directory)
    try:
        fns, _, wcfg, stats = build_from_meta(meta, compute_dtype)
    except (KeyError, TypeError, ValueError) as e:
        raise checkpoint.CheckpointError(
            f"{directory}: meta.json does not describe a buildable model ({e})"
        ) from e
    n_extra = int(np.asarray(stats.in_mean).shape[0]) - 9
    target = jax.eval_shape(fns.init, jax.random.key(0), dummy_history(wcfg.t_obs, n_extra))  # no compute
    params, meta = checkpoint.restore_params(directory, target)
    return fns, params, meta


class Predictor:
    """A trained trajectory model with raw-position inputs; see the module docstring."""

    def __init__(
        self, directory: str | os.PathLike, rate_hz: float | None = None, compute_dtype: str = "float32"
    ):
        self.directory = Path(directory)
        self.fns, self.params, self.meta = load_params(directory, compute_dtype)
        wcfg = C.from_dict(C.WindowConfig, self.meta["window_config"])
        self.t_obs, self.t_fut = wcfg.t_obs, wcfg.t_fut
        self.dt = float(self.meta["dt"])
        self.rate_hz = float(self.meta["rate_hz"])
        self.n_extra = len(self.meta["stats"]["in_mean"]) - 9
        self.probabilistic = self.fns.sample is not None
        if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
        if rate_hz is not None and abs(float(rate_hz) - self.rate_hz) > 1e-6 * self.rate_hz:
            raise ValueError(
                f"{directory}: the model was trained on {self.rate_hz:g} Hz data, not {float(rate_hz):g} Hz; "
                "resample the history or use a checkpoint trained at that rate"
            )
        fns, t_obs, dt, params = self.fns, self.t_obs, self.dt, self.params

        def history(pos, extra):
            p = pos[:, -(t_obs + windows.HISTORY_PAD) :]
            v, a = windows.causal_derivatives(p, dt)
            p = p[:, windows.HISTORY_PAD :]
            origin = p[:, -1]
            return windows.History(p - origin[:, None], v, a, origin, extra[:, -t_obs:])

        def ml(pos, extra):
            h = history(pos, extra)
            return fns.most_likely(params, h) + h.origin[:, None]

        def sample(pos, extra, key, n):
            h = history(pos, extra)
            return fns.sample(params, h, key, n) + h.origin[:, None, None]

        self._ml = jax.jit(ml)  # params closed over: compiled in, not passed per call
        self._sample = jax.jit(sample, static_argnums=3)

    def _inputs(self, positions, extra):
        raw = np.asarray(positions)
        pos = raw.astype(np.float32)
        single = pos.ndim == 2
        if single:
            pos = pos[None]
        if pos.ndim != 3 or pos.shape[-1] != 3:
            raise ValueError(f"positions must have shape (T, 3) or (B, T, 3), got {np.shape(positions)}")
        T = pos.shape[1]
        if T < self.t_obs:
            raise ValueError(f"history too short: {T} samples, the model needs at least t_obs = {self.t_obs}")
        if not np.isfinite(pos).all():
            b, t = np.argwhere(~np.isfinite(pos).all(axis=-1))[0]
            raise ValueError(f"positions contain NaN/inf (batch {b}, sample {t})")
        fields.float32_resolves_motion("positions", "positions", raw)  # float64 given: not erased by the cast
        need = self.t_obs + windows.HISTORY_PAD
        if T < need:
            pos = np.concatenate([np.repeat(pos[:, :1], need - T, axis=1), pos], axis=1)
        if extra is None:
            if self.n_extra:
                raise ValueError(
                    f"this model reads {self.n_extra} extra channels per step (the human branch: the force "
                    f"f_h, N): give them as extra (T, {self.n_extra}) (in a history file: columns fx,fy,fz in a "
                    "CSV, or an array 'extra' in an NPZ)"
                )
            ext = np.zeros((pos.shape[0], pos.shape[1], 0), np.float32)
        else:
            ext = np.asarray(extra, np.float32)
            ext = ext[None] if ext.ndim == 2 else ext
            if ext.shape[0] != pos.shape[0] or ext.shape[-1] != self.n_extra or ext.shape[1] < self.t_obs:
                raise ValueError(
                    f"extra must have shape (T >= {self.t_obs}, {self.n_extra}) per history, got {np.shape(extra)}"
                )
            if not np.isfinite(ext).all():
                raise ValueError("extra channels contain NaN/inf")
        return pos, ext, single  # numpy: jit copies them to the device in its own dispatch

    def _finite(self, out: np.ndarray, pos) -> np.ndarray:
        """Refuse a non-finite prediction instead of returning it (inputs far outside the training data
        overflow the standardised features)."""
        if not np.isfinite(out).all():
            b = int(np.argmax(~np.isfinite(out.reshape(out.shape[0], -1)).all(axis=1)))
            peak = float(np.abs(np.asarray(pos[b])).max())
            raise ValueError(
                f"the prediction for history {b} is not finite: its positions (largest |value| {peak:.3g} m) "
                f"are far outside what {self.directory} was trained on"
            )
        return out

    def most_likely(self, positions, extra=None) -> np.ndarray:
        """(T, 3) or (B, T, 3) absolute positions -> (T_fut, 3) or (B, T_fut, 3) absolute positions."""
        pos, ext, single = self._inputs(positions, extra)
        out = self._finite(np.asarray(self._ml(pos, ext)), pos)
        return out[0] if single else out

    def sample(self, positions, key: jax.Array, n: int = 20, extra=None) -> np.ndarray:
        """n futures: (n, T_fut, 3), or (B, n, T_fut, 3) for a batch of histories."""
        if not self.probabilistic:
            raise ValueError(f"{self.meta['model']} is deterministic: it has no samples (use most_likely)")
        if isinstance(n, bool) or not float(n).is_integer() or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n}")
        pos, ext, single = self._inputs(positions, extra)
        out = self._finite(np.asarray(self._sample(pos, ext, key, int(n))), pos)
        return out[0] if single else out


def load_predictor(
    directory: str | os.PathLike, rate_hz: float | None = None, compute_dtype: str = "float32"
) -> Predictor:
    """Load a checkpoint directory as a :class:`Predictor`; ``rate_hz`` refuses a model of another rate;
    ``compute_dtype`` "bfloat16" runs a DTRT checkpoint's network in bfloat16 (a named option for GPU
    throughput: Table I ADE within 0.1 mm of float32, ``results/bf16_table1_check.md``)."""
    return Predictor(directory, rate_hz=rate_hz, compute_dtype=compute_dtype)
