"""Evaluation that composes data, models and metrics: data-set statistics and reference predictors.

Numbers in reports are in mm (errors), m (lengths), m/s (speeds).
"""

from __future__ import annotations

import jax
import numpy as np

from dtrt_jax import config as C
from dtrt_jax import metrics
from dtrt_jax.data import traj100k, windows
from dtrt_jax.models import reference, registry


def trajectory_stats(ts: traj100k.TrajectorySet) -> dict:
    """Length, displacement, path-length ratio and speed statistics of every trajectory."""
    o = ts.offsets
    disp, path, peak, mean_speed = [], [], [], []
    for i in range(ts.n):
        p = ts.ee_pos[o[i] : o[i + 1]].astype(np.float64)
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        d = np.linalg.norm(p[-1] - p[0])
        disp.append(d)
        path.append(step.sum())
        speed = step * ts.frequency
        peak.append(speed.max() if speed.size else 0.0)
        mean_speed.append(speed.mean() if speed.size else 0.0)
    disp, path = np.array(disp), np.array(path)
    ratio = path / np.maximum(disp, 1e-9)
    q = lambda a: {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "p05": float(np.percentile(a, 5)),
        "p95": float(np.percentile(a, 95)),
    }  # noqa: E731
    return {
        "n_trajectories": ts.n,
        "frequency_hz": ts.frequency,
        "source": ts.source,
        "length_samples": {
            **q(ts.lengths.astype(float)),
            "min": int(ts.lengths.min()),
            "max": int(ts.lengths.max()),
        },
        "displacement_m": q(disp),
        "path_length_m": q(path),
        "path_over_displacement": q(ratio),
        "peak_speed_m_s": q(np.array(peak)),
        "mean_speed_m_s": q(np.array(mean_speed)),
    }


def dataset_from_file(ts: traj100k.TrajectorySet, cfg: C.WindowConfig) -> windows.WindowDataset:
    """The windowed data set of a trajectory file (trajectories too short for one window are left out)."""
    o = ts.offsets
    need = windows.min_length(cfg)
    pos = [ts.ee_pos[o[i] : o[i + 1]] for i in range(ts.n) if ts.lengths[i] >= need]
    if len(pos) < 2:
        raise ValueError(f"only {len(pos)} trajectories have the {need} samples one window needs")
    return windows.make_dataset(pos, ts.frequency, cfg)


def reference_errors(ds: windows.WindowDataset, n_fit_epochs: int = 4) -> dict:
    """ADE/FDE (mm) of constant velocity and the 8->12 linear least-squares map on the test windows."""
    cfg = ds.cfg
    key = jax.random.key(cfg.split_seed + 1)
    past, fut = [], []
    for e in range(n_fit_epochs):
        w = windows._epoch_windows_jit(ds.train, key, e, cfg, ds.dt)
        past.append(np.asarray(w.past_pos))
        fut.append(np.asarray(w.fut_pos))
    W = reference.fit_linear(np.concatenate(past), np.concatenate(fut))
    test = ds.test
    preds = {
        "constant_velocity": reference.constant_velocity(test.past_pos, cfg.t_fut),
        "linear_least_squares": reference.linear_predict(W, test.past_pos),
    }
    out = {}
    for name, pred in preds.items():
        out[name] = {
            "ade_mm": float(metrics.ade(pred, test.fut_pos).mean() * 1e3),
            "fde_mm": float(metrics.fde(pred, test.fut_pos).mean() * 1e3),
        }
    return out


def data_report(ts: traj100k.TrajectorySet, cfg: C.WindowConfig = C.WindowConfig()) -> dict:
    """Trajectory statistics plus reference-predictor errors under the windowing protocol ``cfg``."""
    ds = dataset_from_file(ts, cfg)
    return {
        "trajectories": trajectory_stats(ts),
        "protocol": {
            "rate_hz": ds.rate_hz,
            "t_obs": cfg.t_obs,
            "t_fut": cfg.t_fut,
            "stride": cfg.stride,
            "n_train_trajectories": int(len(ds.train_traj)),
            "n_val_trajectories": int(len(ds.val_traj)),
            "n_test_trajectories": int(len(ds.test_traj)),
            "n_train_sequences": ds.n_train_sequences,
            "n_test_windows": ds.test.n,
        },
        "reference_predictors": reference_errors(ds),
    }


def format_data_report(report: dict, title: str = ""):
    """A rich renderable (two tables) of :func:`data_report`'s output."""
    from rich.console import Group
    from rich.table import Table

    t = report["trajectories"]
    stats = Table(title=f"trajectories {title}".strip())
    for col in ("quantity", "median", "mean", "p05", "p95"):
        stats.add_column(col, justify="right" if col != "quantity" else "left")
    for name, unit in (
        ("length_samples", "samples"),
        ("displacement_m", "m"),
        ("path_length_m", "m"),
        ("path_over_displacement", ""),
        ("peak_speed_m_s", "m/s"),
        ("mean_speed_m_s", "m/s"),
    ):
        q = t[name]
        stats.add_row(f"{name} {unit}".strip(), *(f"{q[k]:.3f}" for k in ("median", "mean", "p05", "p95")))
    p = report["protocol"]
    ref = Table(
        title=(
            f"reference predictors: {p['n_test_windows']} test windows, {p['rate_hz']:g} Hz, "
            f"{p['t_obs']} -> {p['t_fut']}"
        )
    )
    for col in ("predictor", "ADE mm", "FDE mm"):
        ref.add_column(col, justify="right" if col != "predictor" else "left")
    for name, r in report["reference_predictors"].items():
        ref.add_row(name, f"{r['ade_mm']:.2f}", f"{r['fde_mm']:.2f}")
    return Group(stats, ref)


# --------------------------------------------------------------------------------------------------------
# trained models
# --------------------------------------------------------------------------------------------------------


def make_prediction_eval(fns, n_samples: int = 20, extras: dict | None = None):
    """A jit-compiled ``(params, windows, key) -> per-window errors (m)`` for a model's ModelFns.

    Returns ml_ade, ml_fde (B,) from ``most_likely`` and, for probabilistic models, min_ade, min_fde (B,)
    over ``n_samples`` draws, each minimised independently (Trajectron++ convention). ``extras`` maps a
    label to ``(params, history) -> candidates (B, K, T_fut, 3)`` (``registry.build_extras``; a
    ``(fn, description)`` pair is accepted too): their min-ADE/min-FDE come back as ``<label>_ade`` and
    ``<label>_fde``.
    """
    extra_fns = {k: (v[0] if isinstance(v, tuple) else v) for k, v in (extras or {}).items()}

    def errors(params, w, key):
        h = w.history()
        ml = fns.most_likely(params, h)
        out = {"ml_ade": metrics.ade(ml, w.fut_pos), "ml_fde": metrics.fde(ml, w.fut_pos)}
        if fns.sample is not None:
            samples = fns.sample(params, h, key, n_samples)
            out["min_ade"], out["min_fde"] = metrics.best_of_n(samples, w.fut_pos)
        for label, candidates in extra_fns.items():
            out[f"{label}_ade"], out[f"{label}_fde"] = metrics.best_of_n(candidates(params, h), w.fut_pos)
        return out

    f = jax.jit(errors)
    f.n_samples = n_samples  # type: ignore[attr-defined]
    return f


def prediction_errors(eval_fn, params, w: windows.Windows, key: jax.Array, batch_size: int = 2048) -> dict:
    """Mean errors in mm over all windows ``w``, evaluated in fixed-size batches (the last one padded, so
    one compile serves every data set size)."""
    n = w.n
    if n == 0:
        raise ValueError("no windows to evaluate")
    bs = min(batch_size, n)
    sums: dict[str, float] = {}
    for i, start in enumerate(range(0, n, bs)):
        idx = np.minimum(np.arange(start, start + bs), n - 1)
        valid = np.arange(start, start + bs) < n
        out = jax.device_get(
            eval_fn(params, jax.tree.map(lambda x, idx=idx: x[idx], w), jax.random.fold_in(key, i))
        )
        for k, v in out.items():
            sums[k] = sums.get(k, 0.0) + float(np.asarray(v, np.float64)[valid].sum())
    return {f"{k}_mm": v / n * 1e3 for k, v in sums.items()} | {"n_windows": n}


def evaluate_checkpoint(
    directory,
    ts: traj100k.TrajectorySet,
    n_samples: int = 20,
    split: str = "test",
    compute_dtype: str = "float32",
) -> dict:
    """ML and best-of-N ADE/FDE (mm) of a checkpoint on a data file's test windows, under the checkpoint's
    own windowing protocol. Refuses a data file whose rate does not match the model's. ``compute_dtype``
    "bfloat16": the predictions' network in bfloat16 (`models.registry.build`; DTRT only)."""
    from dtrt_jax.training import predictor

    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"n_samples (best-of-N) must be an integer >= 1, got {n_samples!r}")
    fns, params, meta = predictor.load_params(directory, compute_dtype)
    _, model_cfg, wcfg, stats = predictor.build_from_meta(meta)
    extras = registry.build_extras(meta["model"], model_cfg, stats, wcfg.t_obs, wcfg.t_fut, float(meta["dt"]))
    rate = ts.frequency / wcfg.stride
    if abs(rate - meta["rate_hz"]) > 1e-6:
        raise ValueError(
            f"{directory}: the model runs at {meta['rate_hz']:g} Hz but this {ts.frequency} Hz file at stride "
            f"{wcfg.stride} gives {rate:g} Hz"
        )
    ds = dataset_from_file(ts, wcfg)
    w = ds.test if split == "test" else ds.val
    errs = prediction_errors(make_prediction_eval(fns, n_samples, extras), params, w, jax.random.key(0))
    out = {
        "model": meta["model"],
        "checkpoint": str(directory),
        "split": split,
        "protocol": {"rate_hz": ds.rate_hz, "t_obs": wcfg.t_obs, "t_fut": wcfg.t_fut, "stride": wcfg.stride},
        "n_windows": errs["n_windows"],
        "compute_dtype": compute_dtype,
        "most_likely": {"ade_mm": errs["ml_ade_mm"], "fde_mm": errs["ml_fde_mm"]},
    }
    if "min_ade_mm" in errs:
        out[f"best_of_{n_samples}"] = {"ade_mm": errs["min_ade_mm"], "fde_mm": errs["min_fde_mm"]}
    if extras:
        out["extra_metrics"] = {
            label: {"ade_mm": errs[f"{label}_ade_mm"], "fde_mm": errs[f"{label}_fde_mm"], "description": desc}
            for label, (_, desc) in extras.items()
        }
    return out
