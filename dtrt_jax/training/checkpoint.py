"""Checkpoints (orbax). The only module that imports orbax, so an API change touches one file.

A checkpoint directory::

    DIR/meta.json          what the model is: name, model/window/train configs, data statistics, rate,
                           data description, and pointers to the current "last" and "best" entries
    DIR/state_<step>/      orbax: the full TrainState (params + optimiser state + step), for resuming
    DIR/params_<step>/     orbax: parameters only, the best validation result so far
    DIR/log.jsonl          one JSON object per logged training call / evaluation

A new entry is written under a fresh name first; only then is ``meta.json`` rewritten (atomically) to point
at it, and the superseded entry removed. An interruption at any moment leaves a loadable checkpoint.
A shipped checkpoint (``checkpoints/``) keeps only ``meta.json`` and its best ``params_<step>/``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from dtrt_jax.fileio import write_text

FORMAT = "dtrt_jax-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A missing, truncated or incompatible checkpoint."""


def _checkpointer():
    import orbax.checkpoint as ocp

    return ocp.StandardCheckpointer()


def _save_tree(path: Path, tree: Any) -> None:
    ckptr = _checkpointer()
    ckptr.save(path.absolute(), tree, force=True)
    ckptr.wait_until_finished()
    ckptr.close()


def _abstract_leaf(x: Any) -> jax.ShapeDtypeStruct:
    """Shape, dtype and placement a leaf is restored to: the target's own sharding when it is a jax.Array,
    else the default device. Naming the placement matters: without it orbax re-creates the sharding stored
    at save time, and a checkpoint written on a CPU then fails on a GPU ("topology mismatch")."""
    if isinstance(x, jax.Array):
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
    x = np.asarray(x)
    return jax.ShapeDtypeStruct(
        x.shape, x.dtype, sharding=jax.sharding.SingleDeviceSharding(jax.devices()[0])
    )


def _restore_tree(path: Path, target: Any) -> Any:
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint entry is missing (meta.json points at it)")
    abstract = jax.tree.map(_abstract_leaf, target)
    ckptr = _checkpointer()
    try:
        return ckptr.restore(path.absolute(), abstract)
    except Exception as e:  # orbax raises many types (ValueError, KeyError, FileNotFoundError, ...)
        raise CheckpointError(
            f"{path}: cannot restore ({type(e).__name__}: {str(e)[:300]}); the checkpoint is truncated or was "
            "written by an incompatible model/config"
        ) from e
    finally:
        ckptr.close()


def read_meta(directory: str | os.PathLike) -> dict:
    """The checkpoint's meta.json, validated (format and version)."""
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: no such checkpoint directory")
    f = d / "meta.json"
    if not f.exists():
        raise CheckpointError(f"{d}: not a dtrt_jax checkpoint (no meta.json)")
    try:
        meta = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{f}: corrupt meta.json ({e})") from e
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{f}: not a dtrt_jax checkpoint (format {meta.get('format')!r})")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"{f}: checkpoint version {meta.get('version')}, this dtrt_jax reads {VERSION}")
    return meta


def write_meta(directory: str | os.PathLike, meta: dict) -> None:
    meta = {**meta, "format": FORMAT, "version": VERSION}
    write_text(Path(directory) / "meta.json", json.dumps(meta, indent=2, sort_keys=True))


def _replace_entry(
    directory: Path, meta: dict, slot: str, prefix: str, step: int, tree: Any, extra: dict
) -> dict:
    name = f"{prefix}_{step:09d}"
    path = directory / name
    if path.exists():  # left over from an interrupted save of the same step
        shutil.rmtree(path)
    _save_tree(path, tree)
    old = meta.get(slot, {}).get("dir")
    meta = {**meta, slot: {"dir": name, "step": step, **extra}}
    write_meta(directory, meta)
    if old and old != name:
        shutil.rmtree(directory / old, ignore_errors=True)
    return meta


def save_last(directory: str | os.PathLike, meta: dict, state: Any) -> dict:
    """Save the full training state as the "last" entry; returns the updated meta."""
    return _replace_entry(Path(directory), meta, "last", "state", int(state.step), state, {})


def save_best(directory: str | os.PathLike, meta: dict, params: Any, step: int, metrics: dict) -> dict:
    """Save ``params`` as the "best" entry (with the validation metrics that made it best)."""
    return _replace_entry(Path(directory), meta, "best", "params", step, params, {"metrics": metrics})


def restore_state(directory: str | os.PathLike, target: Any) -> tuple[Any, dict]:
    """The "last" training state, restored into the structure of ``target``; and the meta."""
    meta = read_meta(directory)
    if "last" not in meta:
        raise CheckpointError(f"{directory}: has no training state to resume from (only {sorted(meta)})")
    return _restore_tree(Path(directory) / meta["last"]["dir"], target), meta


def restore_params(directory: str | os.PathLike, target: Any) -> tuple[Any, dict]:
    """Parameters of the "best" entry, restored into the structure of ``target``; and the meta."""
    meta = read_meta(directory)
    if "best" not in meta:
        raise CheckpointError(
            f"{directory}: has no evaluated parameters yet (training stopped before its first evaluation)"
        )
    return _restore_tree(Path(directory) / meta["best"]["dir"], target), meta


def append_log(directory: str | os.PathLike, record: dict) -> None:
    """Append one JSON line to DIR/log.jsonl (a log, not a result: append is fine)."""
    with open(Path(directory) / "log.jsonl", "a") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def export_best(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a run's best parameters, meta.json and log into ``dst`` without the optimiser state (a small
    checkpoint to ship or share; it loads with ``load_predictor`` but cannot be resumed)."""
    src, dst = Path(src), Path(dst)
    meta = read_meta(src)
    if "best" not in meta:
        raise CheckpointError(f"{src}: no evaluated parameters to export")
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    shutil.copytree(src / meta["best"]["dir"], dst / meta["best"]["dir"])
    if (src / "log.jsonl").exists():
        shutil.copy2(src / "log.jsonl", dst / "log.jsonl")
    write_meta(dst, {k: v for k, v in meta.items() if k != "last"} | {"exported_from": str(src)})
    return dst
