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
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as sps

from dtrt_jax import config as C
from dtrt_jax import methods as M
from dtrt_jax import metrics
from dtrt_jax.fileio import enable_compilation_cache, save_npz, write_text
from dtrt_jax.sim import rollout, scene

PAPER = {
    "franceschi": {"theta_deg": 91.9, "i_asst": -1.6, "mu_pct": 32.8},
    "ma_cheng": {"theta_deg": 86.3, "i_asst": 0.8, "mu_pct": 40.8},
    "dtrt": {"theta_deg": 76.4, "i_asst": 1.5, "mu_pct": 61.8, "w": 3.5},
}
"""the paper's pHRC metrics (DESIGN §9; W given for DTRT only)"""

FIELDS = (
    ("theta_deg", "θ [deg]"),
    ("i_asst", "I_ASST [N]"),
    ("mu_pct", "μ [%]"),
    ("w", "W [J]"),
    ("w_pos", "W⁺ [J]"),
    ("n_collisions", "collisions / ep."),
    ("collided", "collided [%]"),
    ("success", "success [%]"),
    ("goal_reached", "goal reached [%]"),
    ("time_to_goal", "time to goal [s]"),
    ("min_clearance", "min clearance [cm]"),
)
PERCENT = {"collided", "success", "goal_reached"}


# --------------------------------------------------------------------------------------------------------
# per-episode metrics and aggregation (pure numpy/jax: tested in tests/test_phrc_metrics_experiment.py)
# --------------------------------------------------------------------------------------------------------


def episode_metrics(ep: rollout.Episode, dt: float, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """Batched numpy Episode (B, T, ...) -> dict of (B,) arrays (NaN where a metric is undefined)."""
    s, o = ep.series, ep.outcome
    summ = metrics.phrc_summary(
        jnp.asarray(s.f_r),
        jnp.asarray(s.f_h),
        jnp.asarray(s.xd),
        dt,
        jnp.asarray(s.guiding),
        mcfg.f_h_min,
        mcfg.f_r_min,
    )
    out = {k: np.asarray(summ[k], np.float64) for k in ("theta_deg", "i_asst", "mu_pct", "n_valid")}
    out["w"] = np.asarray(o.human_work, np.float64)
    out["w_pos"] = np.asarray(o.human_work_pos, np.float64)
    out["n_collisions"] = np.asarray(o.n_collisions, np.float64)
    out["collided"] = np.asarray(o.collided, np.float64)
    out["success"] = np.asarray(o.success, np.float64)
    out["goal_reached"] = np.asarray(o.goal_reached, np.float64)
    out["time_to_goal"] = np.where(o.goal_reached, np.asarray(o.time_to_goal, np.float64), np.nan)
    clr = np.asarray(o.min_clearance, np.float64)
    out["min_clearance"] = np.where(clr < 1e2, clr, np.nan)
    out["guided_time"] = np.asarray(o.guided_time, np.float64)
    return out


def mean_ci(values: np.ndarray, level: float = 0.95) -> dict:
    """Mean and half-width of the Student-t confidence interval over the finite values: {mean, ci, n, std}."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return {"mean": float("nan"), "ci": float("nan"), "n": 0, "std": float("nan")}
    mean = float(v.mean())
    if n == 1:
        return {"mean": mean, "ci": float("nan"), "n": 1, "std": float("nan")}
    std = float(v.std(ddof=1))
    half = float(sps.t.ppf(0.5 + level / 2.0, n - 1) * std / np.sqrt(n))
    return {"mean": mean, "ci": half, "n": n, "std": std}


def aggregate(per_episode: dict) -> dict:
    """{field: mean_ci(...)} with the percentages and clearance (cm) scaled for reporting."""
    out = {}
    for k, _ in FIELDS:
        v = per_episode[k]
        scale = 100.0 if k in PERCENT or k == "min_clearance" else 1.0
        r = mean_ci(v)
        out[k] = {kk: (vv * scale if kk in ("mean", "ci", "std") else vv) for kk, vv in r.items()}
    return out


# --------------------------------------------------------------------------------------------------------
# running chunks
# --------------------------------------------------------------------------------------------------------


def _chunk_path(out: Path, name: str, seed: int, start: int) -> Path:
    return out / "phrc_metrics_chunks" / f"{name}_s{seed}_{start:06d}.npz"


def _scene_path(out: Path, name: str, seed: int) -> Path:
    return out / "phrc_metrics_chunks" / f"{name}_s{seed}_scene.npz"


def _make_runner(sim_cfg: C.SimConfig, method: M.Method, backend: str):
    if backend == "cpu":
        from dtrt_jax.sim import cpu as sim_cpu

        run = sim_cpu.make_runner(sim_cfg, method.controller)
        return lambda keys, case, wh: run(keys, method.params, case, wh)
    sim = rollout.make_simulator(sim_cfg, method.controller)
    batched = rollout.batched(sim)
    return lambda keys, case, wh: jax.tree.map(np.asarray, batched(keys, method.params, case, wh))


def _pred_series(name: str, aux) -> np.ndarray:
    """The recorded predictions of one episode as (T, F, 3) positions (F = 1 for one-step estimators)."""
    if name in ("cremer",):
        return np.asarray(aux)[:, None, :]
    if name == "ma_cheng":
        return np.asarray(aux[0])[:, None, :]
    if name == "franceschi":
        return np.asarray(aux)
    if name == "dtrt":
        return np.asarray(aux[1])  # the human branch's forecast
    return np.zeros((np.asarray(aux).shape[0] if np.ndim(aux) else 0, 0, 3))


def run_method(name: str, args, out: Path, log=print, t_start: float | None = None) -> list[Path]:
    method = M.make_method(name, seed=args.seed, **_dirs(args))
    sim_cfg = M.sim_config(name, C.SimConfig(duration=args.duration, record_series=True))
    dt = 1.0 / sim_cfg.control_hz
    keys_all = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(args.seed), i))(jnp.arange(args.n))
    runner = None
    paths = []
    for start in range(0, args.n, args.chunk):
        path = _chunk_path(out, name, args.seed, start)
        paths.append(path)
        if path.exists():
            continue
        if args.deadline_s is not None and time.perf_counter() - (t_start or 0.0) > args.deadline_s:
            log(f"{name}: deadline reached before episode {start}; re-run to resume")
            break
        if runner is None:
            runner = _make_runner(sim_cfg, method, args.backend)
        stop = min(start + args.chunk, args.n)
        idx = np.arange(start, start + args.chunk) % args.n  # pad the last chunk: one compiled shape
        t0 = time.perf_counter()
        ep = runner(
            keys_all[idx], jnp.full((idx.size,), scene.CASE_AVOID, jnp.int32), jnp.ones((idx.size,), bool)
        )
        secs = time.perf_counter() - t0
        keep = stop - start
        per = {k: v[:keep] for k, v in episode_metrics(ep, dt).items()}
        save_npz(path, index=np.arange(start, stop), seconds=np.asarray(secs), **per)
        if start == 0:
            s = jax.tree.map(lambda a: a[0], ep.series)
            sc = jax.tree.map(lambda a: np.asarray(a[0]), ep.scene)
            save_npz(
                _scene_path(out, name, args.seed),
                t=s.t, x=s.x, f_h=s.f_h, f_r=s.f_r, kappa=s.kappa, x_ref=s.x_ref, guiding=s.guiding,
                pred=_pred_series(name, s.aux).astype(np.float32),
                obstacle_pos=sc.obstacles.pos, obstacle_top=sc.obstacles.top, obstacle_radius=sc.obstacles.radius,
                obstacle_active=sc.obstacles.active, start=sc.task.start, goal=sc.task.goal,
            )  # fmt: skip
        log(f"{name}: episodes {start}-{stop - 1} in {secs:.1f} s -> {path}")
    return paths


def _dirs(args) -> dict:
    return {
        "ma_cheng_dir": args.ma_cheng_dir,
        "franceschi_dir": args.franceschi_dir,
        "dtrt_dir": args.dtrt_dir,
    }


def load_chunks(out: Path, name: str, seed: int) -> dict | None:
    files = sorted((out / "phrc_metrics_chunks").glob(f"{name}_s{seed}_[0-9]*.npz"))
    if not files:
        return None
    parts = []
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            parts.append({k: z[k] for k in z.files})
    keys = [k for k in parts[0] if k != "seconds"]
    cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    _, first = np.unique(cat["index"], return_index=True)
    cat = {k: v[first] for k, v in cat.items()}
    cat["seconds"] = float(sum(float(p["seconds"]) for p in parts))
    return cat


# --------------------------------------------------------------------------------------------------------
# tables and figure
# --------------------------------------------------------------------------------------------------------


def _fmt(r: dict) -> str:
    if r["n"] == 0 or not np.isfinite(r["mean"]):
        return "–"
    if not np.isfinite(r["ci"]):
        return f"{r['mean']:.2f}"
    return f"{r['mean']:.2f} ± {r['ci']:.2f}"


def write_tables(results: dict, out: Path, meta: dict) -> list[Path]:
    names = [n for n in M.METHODS if n in results]
    head = "| method | episodes | " + " | ".join(lbl for _, lbl in FIELDS) + " |"
    lines = [
        "# pHRC assistance metrics (simulation)",
        "",
        f"Randomised avoid episodes per method: {meta['n']} (seed {meta['seed']}, {meta['duration']} s each), the same "
        f"scenes for every method; {meta['machine']['device']} ({meta['machine']['backend']}, backend "
        f"{meta['backend']}). Mean ± 95% CI (Student t) over the episodes where the metric is defined. θ, I_ASST, μ "
        "over the human-guided samples with |f_h| > 1 N and |f_r| > 0.1 N; W over the whole episode (applied "
        "force). Cremer and Ma & Cheng run with the simulated human guiding full time (their robot has no task "
        "of its own), the others with the human guiding only while detouring.",
        "",
        head,
        "|" + "---|" * (len(FIELDS) + 2),
    ]
    for n in names:
        r = results[n]["aggregate"]
        lines.append(
            f"| {M.LABELS[n]} | {results[n]['episodes']} | "
            + " | ".join(_fmt(r[k]) for k, _ in FIELDS)
            + " |"
        )
    lines += [
        "",
        "Paper (real UR5, DESIGN §9):",
        "",
        "| method | θ [deg] | I_ASST [N] | μ [%] | W [J] |",
        "|---|---|---|---|---|",
    ]
    for n, p in PAPER.items():
        lines.append(
            f"| {M.LABELS[n]} | {p['theta_deg']} | {p['i_asst']} | {p['mu_pct']} | {p.get('w', '–')} |"
        )
    lines += [
        "",
        "Frozen method specs: see `results/phrc_metrics.json` (`specs`) and `dtrt_jax/methods.py`.",
        "",
    ]
    md = write_text(out / "phrc_metrics.md", "\n".join(lines))
    rows = ["method,field,mean,ci95,n"]
    for n in names:
        for k, _ in FIELDS:
            r = results[n]["aggregate"][k]
            rows.append(f"{n},{k},{r['mean']:.6g},{r['ci']:.6g},{r['n']}")
    csv = write_text(out / "phrc_metrics.csv", "\n".join(rows) + "\n")
    js = write_text(
        out / "phrc_metrics.json", json.dumps({"meta": meta, "paper": PAPER, "results": results}, indent=1)
    )
    return [md, csv, js]


def plot_fig5(out: Path, seed: int, names: list[str]) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dtrt_jax.plots import save_figure

    scenes = {}
    for n in names:
        p = _scene_path(out, n, seed)
        if p.exists():
            with np.load(p, allow_pickle=False) as z:
                scenes[n] = {k: z[k] for k in z.files}
    if not scenes:
        return None
    fig = plt.figure(figsize=(16, 4 + 2.2 * len(scenes)))
    gs = fig.add_gridspec(1 + len(scenes), 2, height_ratios=[2.2] + [1] * len(scenes))
    ax_top, ax_side = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    colors = dict(zip(M.METHODS, plt.cm.tab10(np.arange(len(M.METHODS))), strict=True))
    first = next(iter(scenes.values()))
    for j in np.flatnonzero(first["obstacle_active"]):
        pos, top, rad = first["obstacle_pos"][j], first["obstacle_top"][j], first["obstacle_radius"][j]
        ax_top.add_patch(plt.Circle((pos[0], pos[1]), rad, color="0.6", alpha=0.6))
        ax_side.add_patch(plt.Rectangle((pos[1] - rad, 0.0), 2 * rad, top, color="0.6", alpha=0.6))
    for n, s in scenes.items():
        c = colors[n]
        x = s["x"]
        ax_top.plot(x[:, 0], x[:, 1], color=c, lw=1.6, label=M.LABELS[n])
        ax_side.plot(x[:, 1], x[:, 2], color=c, lw=1.6)
        pred = s["pred"]
        if pred.size:
            every = 25
            for k in range(0, pred.shape[0], every):
                ax_side.plot(
                    pred[k, :, 1],
                    pred[k, :, 2],
                    ".-" if pred.shape[1] > 1 else ".",
                    color=c,
                    ms=2,
                    lw=0.8,
                    alpha=0.7,
                )
    for ax in (ax_top, ax_side):
        for name, mk in (("start", "o"), ("goal", "*")):
            p = first[name]
            ax.plot(*(p[[0, 1]] if ax is ax_top else p[[1, 2]]), mk, color="k", ms=9)
    # the view is the paths' extent: a diverging estimate's predictions must not squash the paths
    allx = np.concatenate([s["x"] for s in scenes.values()])
    lo, hi = allx.min(0) - 0.1, allx.max(0) + 0.1
    ax_top.set_xlim(lo[0], hi[0])
    ax_top.set_ylim(lo[1], hi[1])
    ax_side.set_xlim(lo[1], hi[1])
    ax_side.set_ylim(min(lo[2], 0.0), hi[2])
    ax_top.set(xlabel="x [m]", ylabel="y [m]", title="paths, top view (scene 0)")
    ax_side.set(xlabel="y [m]", ylabel="z [m]", title="side view; dots: predictions every 0.25 s")
    ax_top.legend(fontsize=8)
    for i, (n, s) in enumerate(scenes.items()):
        ax = fig.add_subplot(gs[1 + i, :])
        t = s["t"]
        ax.plot(t, np.linalg.norm(s["f_h"], axis=-1), lw=1.0, label="|f_h| measured")
        ax.plot(t, np.linalg.norm(s["f_r"], axis=-1), lw=1.0, label="|f_r|")
        ax.plot(
            t,
            np.sum(s["f_r"] * s["f_h"], -1) / np.maximum(np.linalg.norm(s["f_h"], axis=-1), 1e-6),
            lw=1.0,
            label="f_r·f_h/|f_h|",
        )
        if s["guiding"].any():
            ax.fill_between(
                t, 0, 1, where=s["guiding"], transform=ax.get_xaxis_transform(), alpha=0.1, color="g"
            )
        ax.set_ylabel("N")
        ax.set_title(M.LABELS[n], fontsize=9)
        if i == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=3)
    fig.axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return save_figure(fig, out / "fig5_phrc.png")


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
    ap.add_argument("--dtrt-dir", default="checkpoints/dtrt_phrc")
    ap.add_argument("--aggregate-only", action="store_true")
    ap.add_argument(
        "--deadline-s", type=float, default=None,
        help="start no new chunk after this many seconds (a re-run resumes from the chunks on disk)",
    )  # fmt: skip
    ap.add_argument("--cache", default=None, help="JAX compilation cache dir")
    args = ap.parse_args(argv)
    if args.n < 1 or args.chunk < 1:
        ap.error("--n and --chunk must be >= 1")
    if args.backend == "auto":
        args.backend = "mjx" if jax.default_backend() != "cpu" else "cpu"
        if args.backend == "cpu":
            try:
                import dtrt_jax.sim.cpu  # noqa: F401
            except ImportError:
                args.backend = "mjx"
    enable_compilation_cache(args.cache)
    out = args.out
    skipped = {}
    t_start = time.perf_counter()
    if not args.aggregate_only:
        for name in args.methods:
            ok, why = M.available(name, **_dirs(args))
            if not ok:
                skipped[name] = why
                print(f"skipping {name}: {why}")
                continue
            run_method(name, args, out, t_start=t_start)
    results = {}
    for name in args.methods:
        per = load_chunks(out, name, args.seed)
        if per is None:
            continue
        results[name] = {
            "episodes": int(per["index"].size),
            "run_seconds": per["seconds"],
            "aggregate": aggregate(per),
        }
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
