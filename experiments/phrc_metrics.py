"""pHRC assistance metrics of every method over randomised avoid episodes (DESIGN §8-9; issue 7).

For each method (`dtrt_jax.methods`: impedance, cremer, ma_cheng, franceschi, dtrt) the same N random avoid
scenes (scene i from ``fold_in(key(seed), i)``: same obstacles, human, sensor noise for every method) run
closed loop in the simulator. Per episode:

- θ (deg), I_ASST (N), μ (%) over the human-guided samples (the simulated human's own ``guiding`` label)
  with |f_h| > 1 N and |f_r| > 0.1 N (`PHRCMetricConfig`), from the measured f_h and the method's f_r;
- W (J) = ∫ f_h·ẋ dt with the applied force over the whole episode, signed and its positive part;
- collisions (contact onsets), collided, goal reached, success (goal and no contact), time to goal,
  minimum clearance.

Methods whose robot has no task of its own (Cremer, Ma & Cheng) run with the simulated human guiding full
time (`HumanConfig.full_time`), so their θ/I_ASST/μ are over the whole episode; the others with the human
guiding only while detouring. Aggregates: mean ± 95% CI (Student t, over the episodes where the metric is
defined) → ``results/phrc_metrics.md|csv|json`` beside the paper's numbers, and a Fig. 5-like figure
``results/fig5_phrc.png`` (paths around the obstacle, predictions, forces) for the first scene.

Chunked and resumable: each chunk of ``--chunk`` episodes of one method writes
``<out>/phrc_metrics_chunks/<method>_s<seed>_<start>.npz``; a re-run skips chunks already on disk and
aggregates everything there. The first chunk of each method also keeps its first episode's time series
(``<method>_s<seed>_scene.npz``) for the figure.

    python experiments/phrc_metrics.py                                  # CPU: 16 episodes per method
    python experiments/phrc_metrics.py --n 1024 --chunk 256             # GPU
    python experiments/phrc_metrics.py --aggregate-only                 # tables + figure from the chunks
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from dtrt_jax import config as C
from dtrt_jax import methods as M
from dtrt_jax import phrc_eval as E
from dtrt_jax.fileio import enable_compilation_cache, save_npz

# the per-episode metrics, aggregation, table writer and figure live in the package (`dtrt demo` uses them)
PAPER, FIELDS, PERCENT = E.PAPER, E.FIELDS, E.PERCENT
episode_metrics, mean_ci, aggregate, _fmt = E.episode_metrics, E.mean_ci, E.aggregate, E.fmt
force_roughness = E.force_roughness
_pred_series, write_tables = E.pred_series, E.write_tables


# --------------------------------------------------------------------------------------------------------
# running chunks
# --------------------------------------------------------------------------------------------------------


def _chunk_path(out: Path, name: str, seed: int, start: int) -> Path:
    return out / "phrc_metrics_chunks" / f"{name}_s{seed}_{start:06d}.npz"


def _scene_path(out: Path, name: str, seed: int) -> Path:
    return out / "phrc_metrics_chunks" / f"{name}_s{seed}_scene.npz"


def run_method(name: str, args, out: Path, log=print, t_start: float | None = None, k: int = 0) -> list[Path]:
    """Run (or resume) ``name``'s chunks; for DTRT, ``k`` picks the k-th ``--dtrt-dir`` (training seed),
    whose chunks are named `seed_tag` (``dtrt`` for the first, ``dtrt_<k>`` after)."""
    method = M.make_method(name, seed=args.seed, **_dirs(args, k))
    tag = seed_tag(name, k)
    sim_cfg = M.sim_config(name, C.SimConfig(duration=args.duration, record_series=True))
    dt = 1.0 / sim_cfg.control_hz
    keys_all = E.scene_keys(args.seed, args.n)
    fp = E.fingerprint(method, sim_cfg, n=args.n, chunk=args.chunk)
    runner = None

    def compute(start, idx):
        nonlocal runner
        if runner is None:
            runner = E.make_runner(sim_cfg, method, args.backend)
        ep = E.run_avoid(runner, keys_all[idx])
        if start == 0:
            save_npz(_scene_path(out, tag, args.seed), **E.scene_record(name, ep, 0))
        return episode_metrics(ep, dt)

    try:
        paths = E.run_chunks(
            args.n, args.chunk, lambda s: _chunk_path(out, tag, args.seed, s), fp, compute,
            args.deadline_s, t_start or 0.0, log=lambda m: log(f"{tag}: {m}"),
        )  # fmt: skip
    except ValueError as e:
        raise SystemExit(f"{tag}: {e}") from None
    return paths


def seed_tag(name: str, k: int) -> str:
    return name if k == 0 else f"{name}_{k}"


def _dirs(args, k: int = 0) -> dict:
    return {
        "ma_cheng_dir": args.ma_cheng_dir,
        "franceschi_dir": args.franceschi_dir,
        "dtrt_dir": args.dtrt_dir[k],
    }


def n_seeds(name: str, args) -> int:
    return len(args.dtrt_dir) if name == "dtrt" else 1


def load_chunks(out: Path, name: str, seed: int) -> dict | None:
    return E.load_chunks(sorted((out / "phrc_metrics_chunks").glob(f"{name}_s{seed}_[0-9]*.npz")))


def method_results(out: Path, name: str, args) -> dict | None:
    """{episodes, run_seconds, aggregate} of ``name`` from its chunks; for several DTRT training seeds the
    episodes of all seeds pooled, and ``per_seed`` [{dir, episodes, aggregate}] beside."""
    pers = [load_chunks(out, seed_tag(name, k), args.seed) for k in range(n_seeds(name, args))]
    if any(p is None for p in pers):
        return None
    pooled = {k: np.concatenate([p[k] for p in pers], -1) for k in pers[0] if k != "seconds"}
    res = {
        "episodes": int(pooled["index"].size),
        "run_seconds": float(sum(p["seconds"] for p in pers)),
        "aggregate": aggregate(pooled),
    }
    if len(pers) > 1:
        res["per_seed"] = [
            {"dir": d, "episodes": int(p["index"].size), "aggregate": aggregate(p)}
            for d, p in zip(args.dtrt_dir, pers, strict=True)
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
    return E.plot_fig5(scenes, out / "fig5_phrc.png")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", nargs="+", default=list(M.METHODS), choices=M.METHODS)
    ap.add_argument("--n", type=int, default=16, help="avoid episodes per method")
    ap.add_argument("--chunk", type=int, default=16, help="episodes per compiled call / chunk file")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=1000, help="scene seed (recordings use 0: keep them apart)")
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument(
        "--backend", choices=("auto", "mjx", "cpu"), default="auto",
        help="mjx: MJX physics on the default device; cpu: C MuJoCo physics (sim/cpu.py); auto: mjx on a GPU, else cpu",
    )  # fmt: skip
    ap.add_argument("--ma-cheng-dir", default="checkpoints/ma_cheng_phrc")
    ap.add_argument("--franceschi-dir", default="checkpoints/franceschi_phrc")
    ap.add_argument(
        "--dtrt-dir", nargs="+", default=["checkpoints/dtrt_phrc"],
        help="DTRT checkpoint directories (robot/, human/), one per training seed: the episodes of all are "
        "pooled in the DTRT row and each seed gets a row of its own",
    )  # fmt: skip
    ap.add_argument("--aggregate-only", action="store_true")
    ap.add_argument(
        "--deadline-s", type=float, default=None,
        help="start no new chunk after this many seconds (a re-run resumes from the chunks on disk)",
    )  # fmt: skip
    ap.add_argument("--cache", default=None, help="JAX compilation cache dir")
    args = ap.parse_args(argv)
    if args.n < 1 or args.chunk < 1:
        ap.error("--n and --chunk must be >= 1")
    args.backend = E.resolve_backend(args.backend)
    enable_compilation_cache(args.cache)
    out = args.out
    skipped = {}
    t_start = time.perf_counter()
    if not args.aggregate_only:
        for name in args.methods:
            for k in range(n_seeds(name, args)):
                ok, why = M.available(name, **_dirs(args, k))
                if not ok:
                    skipped[seed_tag(name, k)] = why
                    print(f"skipping {seed_tag(name, k)}: {why}")
                    continue
                run_method(name, args, out, t_start=t_start, k=k)
    results = {}
    for name in args.methods:
        r = method_results(out, name, args)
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
        "what": "issue 7: pHRC assistance metrics over randomised avoid episodes",
        "n": args.n,
        "seed": args.seed,
        "duration": args.duration,
        "backend": args.backend,
        "machine": machine,
        "skipped": skipped,
        "dtrt_dirs": list(args.dtrt_dir),
        "specs": {n: M.SPECS[n] for n in results},
        "config": {
            "sim": dataclasses.asdict(C.SimConfig(duration=args.duration)),
            "metric": dataclasses.asdict(C.PHRCMetricConfig()),
            "dcgt": dataclasses.asdict(C.DCGTConfig()),
        },
    }
    written = write_tables(results, out, meta) if results else []
    try:
        fig = plot_fig5(out, args.seed, list(results))
    except ImportError as e:  # e.g. no matplotlib on a GPU image: draw it later with --aggregate-only
        fig = None
        print(f"figure skipped ({e}); run with --aggregate-only where matplotlib is installed")
    for p in [*written, fig]:
        if p is not None:
            print(f"wrote {p}")
    for n, r in results.items():
        a = r["aggregate"]
        print(
            f"{M.LABELS[n]:28s} θ {_fmt(a['theta_deg'])}  I_ASST {_fmt(a['i_asst'])}  μ {_fmt(a['mu_pct'])}  "
            f"W {_fmt(a['w'])}  collided {_fmt(a['collided'])}%  success {_fmt(a['success'])}%"
        )
    return {"meta": meta, "results": results}


if __name__ == "__main__":
    main()
