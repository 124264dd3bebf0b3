"""Training: one compiled call per outer step (``lax.scan`` over ``steps_per_call`` optimiser steps, state
donated), periodic validation, orbax checkpoints of the last state and the best parameters, exact resume.

Determinism: the batches of epoch e are a pure function of ``(data key, e)`` and the key of step s is
``fold_in(key, s)``; call boundaries depend only on the global step. So a run resumed from its last
checkpoint computes exactly what the uninterrupted run computes.

Data parallelism (``dtrt_jax.parallel``): the run takes a 1-D mesh (default: every device JAX sees). Each
batch (B, ...) is split over the mesh's devices, parameters and optimiser state are replicated, and XLA turns
the batch mean of the loss into per-device partial means plus an all-reduce of the gradients. On one device
the mesh is trivial and the program is the single-device one. The numbers do not depend on the device count
beyond the order of floating-point sums (random draws are sharding-independent), so a run may resume on a
different number of devices. B must be a multiple of the device count.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
import optax

from dtrt_jax import config as C
from dtrt_jax import parallel
from dtrt_jax.data import windows
from dtrt_jax.models import registry
from dtrt_jax.training import checkpoint, evaluate
from dtrt_jax.training.state import TrainState, init_state, make_optimizer


class NonFiniteLossError(RuntimeError):
    """Training produced a NaN/inf loss; nothing after the last good checkpoint was saved."""


@dataclasses.dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    steps: int
    best: dict
    seconds: float
    steps_per_second: float


def make_meta(
    name: str, model_cfg, train_cfg: C.TrainConfig, ds: windows.WindowDataset, data_info: dict
) -> dict:
    """What a checkpoint must record to rebuild its model and refuse mismatched use."""
    return {
        "model": name,
        "model_config": C.plain(model_cfg),  # JSON values: compared with a meta.json read back on resume
        "window_config": C.plain(ds.cfg),
        "train_config": C.plain(train_cfg),
        "stats": windows.stats_to_json(ds.stats),
        "rate_hz": ds.rate_hz,
        "dt": ds.dt,
        "data": data_info,
        "data_fingerprint": windows.fingerprint(ds),
    }


def _check_resumable(old: dict, new: dict, directory: Path) -> None:
    """Refuse to resume a run with another model, configuration, rate or data set.

    The data set is compared by ``windows.fingerprint`` (its content, not the file name); a run written
    before fingerprints existed is compared by its standardisation statistics instead."""
    if "data_fingerprint" in old:
        same_data = old["data_fingerprint"] == new["data_fingerprint"]
    else:
        old_stats = old.get("stats", {})
        same_data = all(
            np.shape(old_stats.get(k)) == np.shape(v) and np.allclose(old_stats[k], v, rtol=1e-5, atol=0)
            for k, v in new["stats"].items()
        )
    if not same_data:

        def describe(m):
            content = f"content {m.get('data_fingerprint', 'unknown')[:12]}"
            return f"{m['data']['file']}, {content}" if m.get("data", {}).get("file") else content

        raise checkpoint.CheckpointError(
            f"{directory} holds a run trained on different data ({describe(old)}; now {describe(new)}); use "
            "another --out, or --no-resume to start over there"
        )
    for field in ("model", "model_config", "window_config", "train_config", "rate_hz"):
        if old.get(field) != new[field]:
            diff = field
            if isinstance(new[field], dict) and isinstance(old.get(field), dict):
                keys = sorted(k for k in new[field] if old[field].get(k) != new[field][k])
                diff = (
                    f"{field}: {', '.join(f'{k} {old[field].get(k)!r} -> {new[field][k]!r}' for k in keys)}"
                )
            raise checkpoint.CheckpointError(
                f"{directory} holds a run with a different configuration ({diff}); use another --out, or "
                "--no-resume to start over there"
            )


def check_resume(
    out_dir: str | Path,
    name: str,
    model_cfg,
    train_cfg: C.TrainConfig,
    ds: windows.WindowDataset,
    data_info: dict | None = None,
) -> None:
    """Refuse, before any work, to continue the run in ``out_dir`` with another model, configuration, rate
    or data (what :func:`train` with ``resume=True`` would refuse); nothing to check for a new directory."""
    out = Path(out_dir)
    checkpoint.check_run_dir(out)
    if (out / "meta.json").exists():
        new = make_meta(name, model_cfg, registry.resolve_train_config(name, train_cfg), ds, data_info or {})
        _check_resumable(checkpoint.read_meta(out), new, out)


def run_keys(seed: int) -> dict[str, jax.Array]:
    """The named keys of a training run: parameter init, per-step noise, epoch batches, validation."""
    k_init, k_step, k_data, k_eval = jax.random.split(jax.random.key(seed), 4)
    return {"init": k_init, "step": k_step, "data": k_data, "eval": k_eval}


def make_train_call(fns, tx: optax.GradientTransformation, step_key: jax.Array, mesh=None):
    """``call(state, batches) -> (state, metrics)``: a ``lax.scan`` of optimiser steps over the leading
    axis of ``batches`` (n, B, ...) (step s uses ``fold_in(step_key, s)``); jit-compiled with the state
    donated.

    mesh: a ``parallel.make_mesh`` mesh: batches are expected split on axis 1 (B) over it
    (``parallel.shard_batch(batches, mesh, axis=1)``), the state replicated (``parallel.replicate``), and the
    new state and the per-step metrics (n,) come back replicated. None: plain jit, no sharding constraints
    (the arrays' own placement decides).
    """
    base_key = step_key

    def one(state: TrainState, batch):
        key = jax.random.fold_in(base_key, state.step)
        (_, metrics), grads = jax.value_and_grad(fns.loss, has_aux=True)(state.params, batch, key, state.step)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {**metrics, "grad_norm": optax.tree.norm(grads)}
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics

    def call(state, batches):
        return jax.lax.scan(one, state, batches)

    if mesh is None:
        return jax.jit(call, donate_argnums=0)
    rep = parallel.replicated(mesh)
    return jax.jit(
        call,
        donate_argnums=0,
        in_shardings=(rep, parallel.batch_sharding(mesh, 1)),
        out_shardings=(rep, rep),
    )


def sharded_eval(eval_fn, mesh):
    """``eval_fn(params, windows, key)`` with the windows split over ``mesh`` whenever their count divides
    the devices (else run as given): the per-window errors are independent, so only their placement
    changes."""

    def f(params, w, key):
        if w.n % mesh.size == 0:
            w = parallel.shard_batch(w, mesh)
        return eval_fn(params, w, key)

    f.n_samples = getattr(eval_fn, "n_samples", None)  # type: ignore[attr-defined]
    return f


def train(
    name: str,
    model_cfg: Any,
    train_cfg: C.TrainConfig,
    ds: windows.WindowDataset,
    out_dir: str | Path,
    *,
    data_info: dict | None = None,
    resume: bool = True,
    stop_after: int | None = None,
    time_limit_s: float | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
    mesh=None,
) -> TrainResult:
    """Train model ``name`` on ``ds`` into ``out_dir`` (checkpoints, meta.json, log.jsonl).

    resume: continue from ``out_dir``'s last state when its configuration matches (else an error).
    stop_after: stop (with a checkpoint) once this many total steps are done — an interruption on purpose.
    time_limit_s: likewise, stop (with a checkpoint) at the first call boundary after this many seconds;
    a later call with the same arguments resumes (chunked runs on a time-limited machine).
    progress(step, total, record): called after every compiled call.
    mesh: the devices to train on, data-parallel (``parallel.make_mesh(n)``); None = every device JAX sees.
    ``train_cfg.batch_size`` must be a multiple of its size. The device count is recorded in meta.json
    ("devices") but is not part of the configuration a resume checks.
    """
    out = Path(out_dir)
    checkpoint.check_run_dir(out)  # before any work: never a file, nor a folder of someone else's files
    train_cfg = registry.resolve_train_config(name, train_cfg)  # "auto" -> the model's optimiser, recorded
    t_obs, t_fut = ds.cfg.t_obs, ds.cfg.t_fut
    fns = registry.build(name, model_cfg, ds.stats, t_obs, t_fut, ds.dt)
    B = train_cfg.batch_size
    mesh = parallel.make_mesh() if mesh is None else mesh
    parallel.check_divisible(B, mesh, "TrainConfig.batch_size")
    spe = ds.n_train_sequences // B
    if spe < 1:
        raise ValueError(f"batch size {B} exceeds the {ds.n_train_sequences} training sequences")
    total = train_cfg.epochs * spe
    tx = make_optimizer(train_cfg, total)
    keys = run_keys(train_cfg.seed)
    data_key = keys["data"]

    example = jax.tree.map(lambda x: x[:2], windows._epoch_windows_jit(ds.train, data_key, 0, ds.cfg, ds.dt))
    # one compiled init (the same numbers as op-by-op, which dispatches hundreds of tiny uncached compiles)
    state = parallel.replicate(init_state(jax.jit(fns.init)(keys["init"], example), tx), mesh)
    meta = make_meta(name, model_cfg, train_cfg, ds, data_info or {})
    meta["devices"] = parallel.describe(mesh)
    meta["n_params"] = int(sum(np.size(x) for x in jax.tree.leaves(state.params)))
    meta["steps_per_epoch"] = spe
    meta["total_steps"] = total

    resume_step = None
    if (out / "meta.json").exists() and resume:
        old = checkpoint.read_meta(out)
        _check_resumable(old, meta, out)
        if "last" in old:
            state, old = checkpoint.restore_state(out, state)
            state = parallel.replicate(state, mesh)
        resume_step = int(state.step)
        # the run's own record of its data stays (same content, perhaps another file name)
        meta = {**meta, **{k: old[k] for k in ("last", "best", "entries", "data") if k in old}}
    meta = checkpoint.open_run(out, meta, resume_step)

    train_call = make_train_call(fns, tx, keys["step"], mesh)
    eval_fn = sharded_eval(evaluate.make_prediction_eval(fns, train_cfg.eval_samples), mesh)
    eval_key = keys["eval"]
    # the epoch's windows are cut on every device from the replicated sequences and come out split on the
    # batch axis, so no batch crosses devices; chunks keep that split
    batches_sharding = parallel.batch_sharding(mesh, 1)
    train_seq = parallel.replicate(ds.train, mesh)
    data_key_rep = parallel.replicate(data_key, mesh)
    epoch_batches = jax.jit(windows.epoch_batches, static_argnums=(3, 4, 5), out_shardings=batches_sharding)
    take = jax.jit(
        lambda b, j, n: jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, j, n), b),
        static_argnums=2,
        out_shardings=batches_sharding,
    )
    best_ade = meta.get("best", {}).get("metrics", {}).get("ml_ade_mm", np.inf)
    step = int(state.step)
    end = total if stop_after is None else min(total, stop_after)
    next_eval = (step // train_cfg.eval_every + 1) * train_cfg.eval_every
    cached_epoch, batches = -1, None
    t0, steps_done = time.perf_counter(), 0

    def evaluate_and_save(state, step):
        nonlocal meta, best_ade
        m = evaluate.prediction_errors(eval_fn, state.params, ds.val, eval_key)
        record = {"kind": "eval", "step": step, "split": "val", **m}
        checkpoint.append_log(out, record)
        # best before last: a run interrupted between the two resumes from the previous last entry, redoes
        # this evaluation and finds the same best; the other order would lose this best for good
        if m["ml_ade_mm"] < best_ade:
            best_ade = m["ml_ade_mm"]
            meta = checkpoint.save_best(out, meta, state.params, step, m)
        meta = checkpoint.save_last(out, meta, state)
        return record

    while step < end:
        epoch, j = divmod(step, spe)
        if epoch != cached_epoch:
            batches = epoch_batches(train_seq, data_key_rep, epoch, ds.cfg, ds.dt, B)
            cached_epoch = epoch
        n = min(train_cfg.steps_per_call, spe - j)
        chunk = take(batches, j, n)
        state, metrics = train_call(state, chunk)
        metrics = jax.device_get(metrics)
        loss = np.asarray(metrics["loss"])
        if not np.all(np.isfinite(loss)):
            bad = step + int(np.argmax(~np.isfinite(loss)))
            last = meta.get("last", {}).get("step")
            saved = (
                f"the last good checkpoint in {out} is from step {last}" if last is not None else "none saved"
            )
            raise NonFiniteLossError(
                f"non-finite loss at training step {bad} (epoch {epoch}); stopped without saving ({saved})"
            )
        step += n
        steps_done += n
        record = {"kind": "train", "step": step, "epoch": epoch}
        record.update({k: float(np.mean(v)) for k, v in metrics.items()})
        checkpoint.append_log(out, record)
        out_of_time = time_limit_s is not None and time.perf_counter() - t0 > time_limit_s
        if out_of_time:
            end = step
        if step >= next_eval or step >= end:
            record = {**record, **evaluate_and_save(state, step)}
            next_eval = (step // train_cfg.eval_every + 1) * train_cfg.eval_every
        if progress is not None:
            progress(step, total, record)

    seconds = time.perf_counter() - t0
    return TrainResult(
        out_dir=out,
        steps=step,
        best=meta.get("best", {}),
        seconds=seconds,
        steps_per_second=steps_done / seconds if seconds > 0 else float("nan"),
    )
