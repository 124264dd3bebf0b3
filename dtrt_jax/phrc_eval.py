"""pHRC assistance metrics of closed-loop episodes (DESIGN §8-9; issue 7): per-episode θ, I_ASST, μ, W and
collisions, mean ± 95% CI, the table writer and the Fig. 5-like figure. Shared by `experiments/phrc_metrics.py`
(the full comparison) and `dtrt demo` (its short pHRC stage).

Layering: a top-level module like `demo.py`, above `sim/` and `methods.py`. `episode_metrics`, `mean_ci`,
`aggregate`, `pred_series`, `scene_record` are pure (numpy/jax arrays in, arrays/dicts out); `write_tables`
and `plot_fig5` are the impure shell (files; matplotlib imported lazily so a GPU image without it can still
compute the metrics).

Per episode:

- θ (deg), I_ASST (N), μ (%) over the human-guided samples (the simulated human's own ``guiding`` label)
  with |f_h| > 1 N and |f_r| > 0.1 N (`PHRCMetricConfig`), from the measured f_h and the method's f_r
  (`metrics.phrc_summary`);
- W (J) = ∫ f_h·ẋ dt with the applied force over the whole episode, signed and its positive part;
- collisions (contact onsets), collided, goal reached, success (goal and no contact), time to goal,
  minimum clearance.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as sps

from dtrt_jax import config as C
from dtrt_jax import methods as M
from dtrt_jax import metrics
from dtrt_jax.fileio import save_npz, write_text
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
    ("fr_rough", "f_r roughness [N]"),
    ("n_collisions", "collisions / ep."),
    ("collided", "collided [%]"),
    ("success", "success [%]"),
    ("goal_reached", "goal reached [%]"),
    ("time_to_goal", "time to goal [s]"),
    ("min_clearance", "min clearance [cm]"),
)
"""(key, label) of the aggregated fields, in table order"""
PERCENT = {"collided", "success", "goal_reached"}


# --------------------------------------------------------------------------------------------------------
# per-episode metrics and aggregation (pure)
# --------------------------------------------------------------------------------------------------------


def episode_metrics(ep: rollout.Episode, dt: float, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """Batched numpy Episode (series (B, T, ...), outcome (B,)) -> dict of (B,) float64 arrays, NaN where a
    metric is undefined (θ/I_ASST/μ without a valid guided sample, time to goal without reaching it,
    clearance without an active obstacle). ``dt``: control period (s)."""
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
    out["fr_rough"] = force_roughness(np.asarray(s.f_r, np.float64))
    out["n_collisions"] = np.asarray(o.n_collisions, np.float64)
    out["collided"] = np.asarray(o.collided, np.float64)
    out["success"] = np.asarray(o.success, np.float64)
    out["goal_reached"] = np.asarray(o.goal_reached, np.float64)
    out["time_to_goal"] = np.where(o.goal_reached, np.asarray(o.time_to_goal, np.float64), np.nan)
    clr = np.asarray(o.min_clearance, np.float64)
    out["min_clearance"] = np.where(clr < 1e2, clr, np.nan)  # 1e3 = no active obstacle
    out["guided_time"] = np.asarray(o.guided_time, np.float64)
    return out


def force_roughness(f: np.ndarray) -> np.ndarray:
    """RMS over an episode of the tick-to-tick change ‖f[t+1] − f[t]‖ of a (B, T, 3) force, N: (B,). A
    smooth 100 Hz force of amplitude A at frequency ν gives ≈ 2πν·A·Δt/√2 (0.2 N for 30 N at 1 Hz); a force
    alternating ±A every tick gives 2A."""
    d = np.linalg.norm(np.diff(np.asarray(f, np.float64), axis=-2), axis=-1)
    return np.sqrt(np.mean(d * d, axis=-1))


def mean_ci(values: np.ndarray, level: float = 0.95) -> dict:
    """Mean and half-width t_{(1+level)/2, n−1} s/√n of the Student-t confidence interval over the finite
    values: {mean, ci, n, std} (ci NaN for n < 2; everything NaN for n = 0)."""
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
    """{field: mean_ci(...)} over `FIELDS`, with the percentages (×100) and clearance (m -> cm) scaled."""
    out = {}
    for k, _ in FIELDS:
        v = per_episode[k]
        scale = 100.0 if k in PERCENT or k == "min_clearance" else 1.0
        r = mean_ci(v)
        out[k] = {kk: (vv * scale if kk in ("mean", "ci", "std") else vv) for kk, vv in r.items()}
    return out


def fmt(r: dict) -> str:
    """``mean ± ci`` of one `mean_ci` result ("–" where undefined)."""
    if r["n"] == 0 or not np.isfinite(r["mean"]):
        return "–"
    if not np.isfinite(r["ci"]):
        return f"{r['mean']:.2f}"
    return f"{r['mean']:.2f} ± {r['ci']:.2f}"


def pred_series(name: str, aux) -> np.ndarray:
    """The recorded predictions of one episode (its ``series.aux``) as (T, F, 3) positions (F = 1 for
    one-step estimators, F = 0 for methods without a prediction)."""
    if name in ("cremer",):
        return np.asarray(aux)[:, None, :]
    if name == "ma_cheng":
        return np.asarray(aux[0])[:, None, :]
    if name == "franceschi":
        return np.asarray(aux)
    if name == "dtrt":
        return np.asarray(aux[1])  # the human branch's forecast
    return np.zeros((np.asarray(aux).shape[0] if np.ndim(aux) else 0, 0, 3))


def scene_record(name: str, ep: rollout.Episode, i: int = 0) -> dict:
    """Episode ``i`` of a batched numpy Episode as the flat dict of arrays `plot_fig5` draws (time series
    t, x, f_h, f_r, kappa, x_ref, guiding, pred; the scene's obstacles, start and goal)."""
    s = jax.tree.map(lambda a: np.asarray(a[i]), ep.series)
    sc = jax.tree.map(lambda a: np.asarray(a[i]), ep.scene)
    return dict(
        t=s.t, x=s.x, f_h=s.f_h, f_r=s.f_r, kappa=s.kappa, x_ref=s.x_ref, guiding=s.guiding,
        pred=pred_series(name, s.aux).astype(np.float32),
        obstacle_pos=sc.obstacles.pos, obstacle_top=sc.obstacles.top, obstacle_radius=sc.obstacles.radius,
        obstacle_active=sc.obstacles.active, start=sc.task.start, goal=sc.task.goal,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# running episodes
# --------------------------------------------------------------------------------------------------------


def resolve_backend(backend: str) -> str:
    """ "auto" -> "mjx" on an accelerator, else "cpu" (C MuJoCo physics, `sim.cpu`; "mjx" where that cannot
    be imported); "mjx" and "cpu" pass through."""
    if backend != "auto":
        return backend
    if jax.default_backend() != "cpu":
        return "mjx"
    try:
        import dtrt_jax.sim.cpu  # noqa: F401
    except ImportError:
        return "mjx"
    return "cpu"


def make_runner(sim_cfg: C.SimConfig, method: M.Method, backend: str):
    """``run(keys (B,), case (B,), with_human (B,)) -> numpy Episode`` of ``method``: ``backend`` "cpu" is
    C MuJoCo physics (`sim.cpu`), "mjx" the batched MJX rollout on the default device."""
    if backend == "cpu":
        from dtrt_jax.sim import cpu as sim_cpu

        run = sim_cpu.make_runner(sim_cfg, method.controller)
        return lambda keys, case, wh: run(keys, method.params, case, wh)
    if backend != "mjx":
        raise ValueError(f"backend must be 'cpu' or 'mjx', got {backend!r}")
    sim = rollout.make_simulator(sim_cfg, method.controller)
    batched = rollout.batched(sim)
    return lambda keys, case, wh: jax.tree.map(np.asarray, batched(keys, method.params, case, wh))


def fingerprint(method: M.Method, sim_cfg: C.SimConfig, **extra) -> str:
    """What a chunk of closed-loop episodes depends on (the method's frozen spec with its checkpoint and
    controller configuration, the simulator configuration, and ``extra``), as canonical JSON."""
    return json.dumps(
        {"method": method.spec, "sim": dataclasses.asdict(sim_cfg), **extra}, sort_keys=True, default=str
    )


def chunk_done(path: Path, fp: str) -> bool:
    """Whether the chunk file ``path`` exists and was written under fingerprint ``fp``; a chunk written under
    another one (or without one, by an older version) is a ValueError naming the file -- never silently mixed
    into a table."""
    if not path.exists():
        return False
    with np.load(path, allow_pickle=False) as z:
        stored = str(z["fingerprint"]) if "fingerprint" in z.files else None
    if stored != fp:
        raise ValueError(
            f"{path}: made with another configuration (controller, checkpoint, settings, simulator or chunking)"
            f"{'' if stored else ' or by an older version'}; delete it (and its siblings) or use another --out"
        )
    return True


def run_chunks(
    n: int,
    chunk: int,
    path_of: Callable[[int], Path],
    fp: str,
    compute: Callable[[int, np.ndarray], dict],
    deadline_s: float | None = None,
    t_start: float = 0.0,
    log=print,
) -> list[Path]:
    """Resumable chunked evaluation of n episodes: chunk c covers episodes [c·chunk, (c+1)·chunk) and is
    the file ``path_of(start)``. A chunk on disk under fingerprint ``fp`` is kept (another one is an error,
    `chunk_done`); the others are computed by ``compute(start, idx)`` -> {name: array with the episode axis
    last} (idx: the chunk's episode indices, the last chunk padded by wrapping so every call has one
    compiled shape; the padding is cut before saving) and saved with their index, seconds and ``fp``. No
    new chunk starts after ``deadline_s`` seconds from ``t_start`` (``time.perf_counter``). Returns every
    chunk's path (done or not)."""
    paths = []
    for start in range(0, n, chunk):
        path = path_of(start)
        paths.append(path)
        if chunk_done(path, fp):
            continue
        if deadline_s is not None and time.perf_counter() - t_start > deadline_s:
            log(f"deadline reached before episode {start}; re-run to resume")
            break
        stop = min(start + chunk, n)
        t0 = time.perf_counter()
        per = compute(start, np.arange(start, start + chunk) % n)
        secs = time.perf_counter() - t0
        keep = stop - start
        arrays = {k: np.asarray(v)[..., :keep] for k, v in per.items()}
        save_npz(
            path, index=np.arange(start, stop), seconds=np.asarray(secs), fingerprint=np.asarray(fp), **arrays
        )
        log(f"episodes {start}-{stop - 1} in {secs:.1f} s -> {path}")
    return paths


def load_chunks(files: list[Path]) -> dict | None:
    """The `run_chunks` files ``files`` joined along the episode axis (the last), each episode once (by
    ``index``), with their ``seconds`` summed; None when there are none."""
    if not files:
        return None
    parts = []
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            parts.append({k: z[k] for k in z.files if k != "fingerprint"})
    cat = {k: np.concatenate([p[k] for p in parts], axis=-1) for k in parts[0] if k != "seconds"}
    _, first = np.unique(cat["index"], return_index=True)
    cat = {k: v[..., first] for k, v in cat.items()}
    cat["seconds"] = float(sum(float(p["seconds"]) for p in parts))
    return cat


def scene_keys(seed: int, n: int) -> jax.Array:
    """(n,) episode keys: scene i from ``fold_in(key(seed), i)`` (same obstacles, human and sensor noise for
    every method)."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


def run_avoid(runner, keys: jax.Array) -> rollout.Episode:
    """Avoid episodes (obstacle on the path, human active) of ``keys`` (B,) with a `make_runner` runner."""
    b = keys.shape[0]
    return runner(keys, jnp.full((b,), scene.CASE_AVOID, jnp.int32), jnp.ones((b,), bool))


# --------------------------------------------------------------------------------------------------------
# tables and figure (files)
# --------------------------------------------------------------------------------------------------------


def write_tables(results: dict, out: Path, meta: dict, title: str = "pHRC assistance metrics (simulation)"):
    """``out/phrc_metrics.md|csv|json`` from ``results`` {method: {"episodes", "aggregate", ...}} and
    ``meta`` (n, seed, duration, backend, machine {device, backend}, ...). Returns the three paths."""
    out = Path(out)
    names = [n for n in M.METHODS if n in results]
    head = "| method | episodes | " + " | ".join(lbl for _, lbl in FIELDS) + " |"
    lines = [
        f"# {title}",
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
    ]  # fmt: skip
    for n in names:
        r = results[n]["aggregate"]
        seeds = results[n].get("per_seed", [])
        label = M.LABELS[n] + (f" ({len(seeds)} training seeds pooled)" if seeds else "")
        lines.append(
            f"| {label} | {results[n]['episodes']} | " + " | ".join(fmt(r[k]) for k, _ in FIELDS) + " |"
        )
        for s in seeds:
            a = s["aggregate"]
            lines.append(
                f"| &nbsp;&nbsp;{M.LABELS[n]} `{s['dir']}` | {s['episodes']} | "
                + " | ".join(fmt(a[k]) for k, _ in FIELDS)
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
        f"Frozen method specs: see `{out / 'phrc_metrics.json'}` (`specs`) and `dtrt_jax/methods.py`.",
        "",
    ]
    md = write_text(out / "phrc_metrics.md", "\n".join(lines))
    rows = ["method,field,mean,ci95,n"]
    for n in names:
        for k, _ in FIELDS:
            r = results[n]["aggregate"][k]
            rows.append(f"{n},{k},{r['mean']:.6g},{r['ci']:.6g},{r['n']}")
        for s in results[n].get("per_seed", []):
            for k, _ in FIELDS:
                r = s["aggregate"][k]
                rows.append(f"{n}@{s['dir']},{k},{r['mean']:.6g},{r['ci']:.6g},{r['n']}")
    csv = write_text(out / "phrc_metrics.csv", "\n".join(rows) + "\n")
    js = write_text(
        out / "phrc_metrics.json", json.dumps({"meta": meta, "paper": PAPER, "results": results}, indent=1)
    )
    return [md, csv, js]


def plot_fig5(scenes: dict, path: str | Path, scene_label: str = "scene 0") -> Path | None:
    """A Fig. 5-like figure of one scene run by several methods ({method: `scene_record` dict}, the same
    scene): paths around the obstacle (top and side view, predictions every 0.25 s) and, per method, |f_h|,
    |f_r| and f_r's component along f_h over time (guided samples shaded). None when ``scenes`` is empty."""
    if not scenes:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dtrt_jax.plots import save_figure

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
    ax_top.set(xlabel="x [m]", ylabel="y [m]", title=f"paths, top view ({scene_label})")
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
    return save_figure(fig, path)


__all__ = [
    "FIELDS",
    "PAPER",
    "PERCENT",
    "aggregate",
    "episode_metrics",
    "fmt",
    "make_runner",
    "mean_ci",
    "plot_fig5",
    "pred_series",
    "run_avoid",
    "scene_keys",
    "scene_record",
    "write_tables",
]
