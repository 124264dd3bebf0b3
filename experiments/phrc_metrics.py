"""pHRC assistance metrics of every method over randomised avoid episodes (docs/design.md §8-9).

For each method (`dtrt_jax.controllers.catalog`: impedance, cremer, ma_cheng, franceschi, dtrt) the same N random avoid
scenes (scene i from ``fold_in(key(seed), i)``: same obstacles, human, sensor noise for every method) run
closed loop in the simulator. Per episode:

- θ (deg), I_ASST (N), μ (%) over the human-guided samples (the simulated human's own ``guiding`` label)
  with |f_h| > 1 N and |f_r| > 0.1 N (`PHRCMetricConfig`), from the measured f_h and the method's f_r, on
  the paper's f_r (the virtual robot effort, u_r for DCGT: the headline columns) and on the total robot
  force beside them (`phrc.closed_loop.ASSIST_FIELDS`, `closed_loop.BASIS`);
- W (J) = ∫ f_h·ẋ dt with the applied force over the whole episode, signed and its positive part;
- collisions (contact onsets), collided, goal reached, success (goal and no contact), time to goal,
  minimum clearance.

Methods whose robot has no task of its own (Cremer, Ma & Cheng) run with the simulated human guiding full
time (`HumanConfig.full_time`), so their θ/I_ASST/μ are over the whole episode; the others with the human
guiding only while detouring. Aggregates: mean ± 95% CI (Student t, over the episodes where the metric is
defined) → ``results/phrc_metrics.md|csv|json`` beside the paper's numbers, and a Fig. 5-like figure
``results/fig5_phrc.png`` (paths around the obstacle, predictions, forces) for the first scene.

Chunked and resumable (`dtrt_jax.resumable`): each chunk of ``--chunk`` episodes of one method writes
``<out>/phrc_metrics_chunks/<method>_s<seed>_<start>.npz`` under a fingerprint of the method (its checkpoint's
contents), the simulator and the chunking; a re-run skips chunks already on disk and aggregates everything
there, and refuses a chunk of another configuration (chunks of an older metrics version,
`closed_loop.METRICS_VERSION`, included). The first chunk of each method also keeps its first episode's time series
(``<method>_s<seed>_scene.npz``) for the figure.

    python experiments/phrc_metrics.py                                  # CPU: 16 episodes per method
    python experiments/phrc_metrics.py --n 1024 --chunk 256             # GPU
    python experiments/phrc_metrics.py --aggregate-only                 # tables + figure from the chunks
    python experiments/phrc_metrics.py --methods dtrt --runtime paper --out results/paper_law   # K_v 0
"""

from __future__ import annotations

import dataclasses
import os
import platform
from pathlib import Path

import jax
import numpy as np
import tyro

from dtrt_jax import config as C
from dtrt_jax import resumable
from dtrt_jax.controllers import catalog
from dtrt_jax.fileio import enable_compilation_cache, save_npz
from dtrt_jax.phrc import chunked, closed_loop, report
from dtrt_jax.sim.runner import resolve_backend


@dataclasses.dataclass(frozen=True)
class Config(chunked.ChunkedConfig):
    methods: tuple[str, ...] = catalog.METHODS
    duration: float = 10.0
    seed: int = 1000
    """scene seed (the recordings use 0: keep them apart)"""
    ma_cheng_dir: Path = Path("checkpoints/ma_cheng_phrc")
    franceschi_dir: Path = Path("checkpoints/franceschi_phrc")
    dtrt_dir: tuple[Path, ...] = (Path("checkpoints/dtrt_phrc"),)
    """DTRT checkpoint directories (robot/, human/), one per training seed: the episodes of all are pooled
    in the DTRT row and each seed gets a row of its own"""
    runtime: str = "shipped"
    """DTRT's online-estimator configuration, a `config.runtime_preset` name ("paper": K_v 0, the paper's law)"""
    aggregate_only: bool = False
    """tables and figure from the chunks on disk, nothing run"""

    def check(self) -> None:
        super().check()
        if not self.dtrt_dir:
            C.refuse(self, "dtrt_dir", "give at least one DTRT checkpoint directory")
        for m in self.methods:
            catalog.check(m)
        C.runtime_preset(self.runtime)  # a clear error for an unknown name


# --------------------------------------------------------------------------------------------------------
# running chunks
# --------------------------------------------------------------------------------------------------------


CHUNKS = "phrc_metrics_chunks"


def _scene_path(out: Path, name: str, seed: int) -> Path:
    return out / CHUNKS / f"{name}_s{seed}_scene.npz"


def run_method(
    name: str, cfg: Config, log=print, deadline: resumable.Deadline | None = None, k: int = 0
) -> list[Path]:
    """Run (or resume) ``name``'s chunks; for DTRT, ``k`` picks the k-th ``dtrt_dir`` (training seed),
    whose chunks are named `seed_tag` (``dtrt`` for the first, ``dtrt_<k>`` after)."""
    method = make_method(name, cfg, k)
    tag = seed_tag(name, k)
    sim_cfg = catalog.sim_config(name, C.SimConfig(duration=cfg.duration, record_series=True))
    dt = 1.0 / sim_cfg.control_hz
    keys_all = closed_loop.scene_keys(cfg.seed, cfg.n)
    fp = closed_loop.method_fingerprint(
        method, sim_cfg, n=cfg.n, chunk=cfg.chunk, metrics=closed_loop.METRICS_VERSION
    )
    runner = None

    def compute(start, idx):
        nonlocal runner
        if runner is None:
            runner = closed_loop.method_runner(sim_cfg, method, resolve_backend(cfg.backend))
        ep = runner.avoid(keys_all[idx], method.params)
        if start == 0:
            save_npz(_scene_path(cfg.out, tag, cfg.seed), **closed_loop.scene_record(name, ep, 0))
        return closed_loop.episode_metrics(ep, dt)

    return chunked.run_chunked(cfg, CHUNKS, tag, fp, compute, deadline, log=lambda m: log(f"{tag}: {m}"))


def make_method(name: str, cfg: Config, k: int = 0) -> catalog.Method:
    """``name`` with its checkpoint (the k-th DTRT seed's for DTRT) and DTRT's runtime preset."""
    rcfg = C.runtime_preset(cfg.runtime)
    return catalog.make_method(name, seed=cfg.seed, checkpoint=checkpoint_of(cfg, name, k), runtime_cfg=rcfg)


def seed_tag(name: str, k: int) -> str:
    return name if k == 0 else f"{name}_{k}"


def checkpoint_of(cfg: Config, name: str, k: int = 0) -> Path | None:
    """The checkpoint directory ``name`` runs with (the k-th DTRT seed's for DTRT)."""
    return {"ma_cheng": cfg.ma_cheng_dir, "franceschi": cfg.franceschi_dir, "dtrt": cfg.dtrt_dir[k]}.get(name)


def n_seeds(name: str, cfg: Config) -> int:
    return len(cfg.dtrt_dir) if name == "dtrt" else 1


def load_chunks(out: Path, name: str, seed: int) -> dict | None:
    return chunked.load_chunked(out, CHUNKS, name, seed)


def method_results(out: Path, name: str, cfg: Config) -> dict | None:
    """{episodes, run_seconds, aggregate} of ``name`` from its chunks; for several DTRT training seeds the
    episodes of all seeds pooled, and ``per_seed`` [{dir, episodes, aggregate}] beside."""
    pers = [load_chunks(out, seed_tag(name, k), cfg.seed) for k in range(n_seeds(name, cfg))]
    if any(p is None for p in pers):
        return None
    keys = set.intersection(*(set(p) for p in pers)) - {"seconds"}
    pooled = {k: np.concatenate([p[k] for p in pers], -1) for k in keys}
    try:
        agg = closed_loop.aggregate(pooled)
    except ValueError as e:
        raise SystemExit(f"{name} ({out / CHUNKS}/{name}_s{cfg.seed}_*): {e}") from None
    res = {
        "episodes": int(pooled["index"].size),
        "run_seconds": float(sum(p["seconds"] for p in pers)),
        "aggregate": agg,
    }
    if len(pers) > 1:
        res["per_seed"] = [
            {"dir": str(d), "episodes": int(p["index"].size), "aggregate": closed_loop.aggregate(p)}
            for d, p in zip(cfg.dtrt_dir, pers, strict=True)
        ]
    return res


# --------------------------------------------------------------------------------------------------------
# figure
# --------------------------------------------------------------------------------------------------------


def plot_fig5(out: Path, seed: int, names: list[str]) -> Path | None:
    """``out/fig5_phrc.png`` from the first scene of each method kept beside the chunks."""
    import matplotlib  # noqa: F401  (ImportError before anything is read: main() reports it)

    scenes = {}
    for n in names:
        p = _scene_path(out, n, seed)
        if p.exists():
            with np.load(p, allow_pickle=False) as z:
                scenes[n] = {k: z[k] for k in z.files}
    return report.plot_fig5(scenes, out / "fig5_phrc.png")


def run(cfg: Config) -> dict:
    """Run (or resume) every method's chunks, then write the tables and the figure; returns {meta, results}."""
    enable_compilation_cache(cfg.cache)
    out = cfg.out
    skipped, specs = {}, {}
    deadline = resumable.Deadline(cfg.deadline_s)
    for name in cfg.methods:
        for k in range(n_seeds(name, cfg)):
            ok, why = catalog.available(name, checkpoint_of(cfg, name, k))
            if not ok:
                skipped[seed_tag(name, k)] = why
                print(f"skipping {seed_tag(name, k)}: {why}")
                continue
            if k == 0:
                specs[name] = make_method(name, cfg).spec
            if not cfg.aggregate_only:
                run_method(name, cfg, deadline=deadline, k=k)
    results = {}
    for name in cfg.methods:
        r = method_results(out, name, cfg)
        if r is not None:
            results[name] = r
    machine = {
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "jax": jax.__version__,
    }
    meta = {
        "what": "pHRC assistance metrics over randomised avoid episodes",
        "n": cfg.n,
        "seed": cfg.seed,
        "duration": cfg.duration,
        "backend": resolve_backend(cfg.backend),
        "machine": machine,
        "skipped": skipped,
        "dtrt_dirs": [str(d) for d in cfg.dtrt_dir],
        "runtime": cfg.runtime,
        "specs": {n: specs[n] for n in results if n in specs},
        "config": {
            "sim": dataclasses.asdict(C.SimConfig(duration=cfg.duration)),
            "metric": dataclasses.asdict(C.PHRCMetricConfig()),
            "dcgt": dataclasses.asdict(C.DCGTConfig()),
        },
    }
    written = report.write_tables(results, out, meta) if results else []
    try:
        fig = plot_fig5(out, cfg.seed, list(results))
    except ImportError as e:  # e.g. no matplotlib on a GPU image: draw it later with --aggregate-only
        fig = None
        print(f"figure skipped ({e}); run with --aggregate-only where matplotlib is installed")
    except ValueError as e:  # scene files of an older run
        fig = None
        print(f"figure skipped: {e}")
    for p in [*written, fig]:
        if p is not None:
            print(f"wrote {p}")
    for n, r in results.items():
        print(closed_loop.summary_line(catalog.LABELS[n], r["aggregate"], 28))
    return {"meta": meta, "results": results}


if __name__ == "__main__":
    run(tyro.cli(Config))
