"""Closed-loop evaluation of the pHRC methods (docs/design.md §8-9): running a method's episodes, per-episode
θ, I_ASST, μ, W and collisions, mean ± 95% CI. Shared by every pHRC experiment and `dtrt demo`; the tables and
the Fig. 5-like figure are `phrc.report`'s.

`episode_metrics`, `mean_ci`, `aggregate`, `pred_series`, `scene_record` are pure (arrays in, arrays/dicts
out); `method_runner` builds the batched runner of a method (`sim.runner`).

Per episode:

- θ (deg), I_ASST (N), μ (%) over the human-guided samples (the simulated human's own ``guiding`` label)
  with |f_h| > 1 N and |f_r| > 0.1 N (`PHRCMetricConfig`), from the measured f_h and the method's f_r
  (`metrics.phrc_summary`), twice: with the paper's f_r, "the virtual robot effort" (for DCGT the game's
  u_r = −K_r(Y − Y_ref), eq. 10; `sim.interface.Command.f_r_paper`), the headline keys ``theta_deg``,
  ``i_asst``, ``mu_pct``, ``n_valid``; and with the total robot force (`Command.f_r`), the same keys with
  ``_total`` (`BASIS`, `TOTAL`). Each basis has its own valid samples (|f_r| > 0.1 N of its own force);
- W (J) = ∫ f_h·ẋ dt with the applied force over the whole episode, signed and its positive part;
- collisions (contact onsets), collided, goal reached, success (goal and no contact), time to goal,
  minimum clearance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as sps

from dtrt_jax import config as C
from dtrt_jax import metrics, resumable
from dtrt_jax.controllers.catalog import Method
from dtrt_jax.sim import episode, runner

PAPER = {
    "franceschi": {"theta_deg": 91.9, "i_asst": -1.6, "mu_pct": 32.8},
    "ma_cheng": {"theta_deg": 86.3, "i_asst": 0.8, "mu_pct": 40.8},
    "dtrt": {"theta_deg": 76.4, "i_asst": 1.5, "mu_pct": 61.8, "w": 3.5},
}
"""the paper's pHRC metrics (docs/design.md §9; W given for DTRT only)"""

METRICS_VERSION = 2
"""the per-episode metrics' definition, part of every fingerprint of stored per-episode metrics (chunk
files): 1 = θ, I_ASST, μ on the total robot force only (``theta_deg`` then meant the total); 2 = on the
paper's f_r (headline keys) and the total (``_total``). Chunks of version 1 are refused, never mixed in"""

TOTAL = "_total"
"""the suffix of the metrics on the total robot force (`Command.f_r`)"""
ASSIST = ("theta_deg", "i_asst", "mu_pct")
"""the assistance metrics computed on both f_r definitions"""
BASIS = (
    "u_r: the paper's f_r, the virtual robot effort (DCGT: the game's feedback u_r = −K_r(Y − Y_ref), eq. 10; "
    "impedance control −K(x − x_ref) and Cremer −K(x − x_m), the spring toward the reference; Ma & Cheng its "
    "assistance force c K_r(x̂ − x)); total: the whole robot force of the reference model (DCGT: u_r + K_v term "
    "+ feed-forward M ẍ_ref + D ẋ_ref; impedance and Cremer −(K e + D ė)). The paper's numbers are u_r's."
)
"""one sentence naming the two f_r bases, for every table that shows both"""
ASSIST_FIELDS = (
    ("theta_deg", "θ(u_r) [deg]"),
    ("i_asst", "I_ASST(u_r) [N]"),
    ("mu_pct", "μ(u_r) [%]"),
    ("theta_deg" + TOTAL, "θ(total) [deg]"),
    ("i_asst" + TOTAL, "I_ASST(total) [N]"),
    ("mu_pct" + TOTAL, "μ(total) [%]"),
)
"""(key, label) of θ, I_ASST, μ on the paper's f_r (u_r, the headline) and on the total force, in table order;
every pHRC table uses these labels"""

FIELDS = (
    *ASSIST_FIELDS,
    ("w", "W [J]"),
    ("w_pos", "W⁺ [J]"),
    ("fr_rough", "f_r(total) roughness [N]"),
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


def assistance(f_r, f_h, guided, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """θ, I_ASST, μ and their valid-sample count n_valid of one robot force (B, T, 3) against the measured
    f_h (B, T, 3) over the ``guided`` (B, T) samples (`metrics.phrc_summary`) -> dict of (B,) float64."""
    f_r, f_h, guided = jnp.asarray(f_r), jnp.asarray(f_h), jnp.asarray(guided)
    args = (f_r, f_h, guided, mcfg.f_h_min, mcfg.f_r_min)
    theta, n = metrics.phrc_theta(*args)
    out = {"theta_deg": theta, "i_asst": metrics.assistance_index(*args)[0]}
    out["mu_pct"], out["n_valid"] = metrics.assistance_percentage(*args)[0], n
    return {k: np.asarray(v, np.float64) for k, v in out.items()}


def both_bases(f_paper, f_total, f_h, guided, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """`assistance` on the paper's f_r (headline keys theta_deg, i_asst, mu_pct, n_valid) and on the total
    force (the same keys + `TOTAL`)."""
    head = assistance(f_paper, f_h, guided, mcfg)
    tot = assistance(f_total, f_h, guided, mcfg)
    return {**head, **{k + TOTAL: v for k, v in tot.items()}}


def episode_metrics(ep: episode.Episode, dt: float, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """Batched numpy Episode (series (B, T, ...), outcome (B,)) -> dict of (B,) float64 arrays, NaN where a
    metric is undefined (θ/I_ASST/μ without a valid guided sample, time to goal without reaching it,
    clearance without an active obstacle). ``dt``: control period (s). θ, I_ASST, μ, n_valid on the paper's
    f_r (``series.f_r_paper``) and, with the suffix `TOTAL`, on the total robot force (``series.f_r``)."""
    s, o = ep.series, ep.outcome
    out = both_bases(s.f_r_paper, s.f_r, s.f_h, s.guiding, mcfg)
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


def aggregate(
    per_episode: dict, fields: tuple = FIELDS, hundredfold: frozenset | set = PERCENT | {"min_clearance"}
) -> dict:
    """{field: mean_ci(...)} over ``fields`` ((key, label) pairs; default `FIELDS`), the keys in
    ``hundredfold`` scaled ×100 (default: the percentages and the clearance, m -> cm). A field missing from
    ``per_episode`` is a ValueError naming it: per-episode metrics stored before `METRICS_VERSION` 2 (no
    ``_total`` keys, ``theta_deg`` on the total force) are refused, never aggregated as the paper's f_r."""
    missing = [k for k, _ in fields if k not in per_episode]
    if missing:
        stale = any(k.endswith(TOTAL) for k in missing)
        raise ValueError(
            f"per-episode metrics lack {missing}"
            + (
                "; they were stored before the metrics carried both f_r definitions (METRICS_VERSION "
                f"{METRICS_VERSION}: θ, I_ASST, μ on the paper's f_r, the total force beside): delete those "
                "chunk files and run again"
                if stale
                else ""
            )
        )
    out = {}
    for k, _ in fields:
        scale = 100.0 if k in hundredfold else 1.0
        r = mean_ci(per_episode[k])
        out[k] = {kk: (vv * scale if kk in ("mean", "ci", "std") else vv) for kk, vv in r.items()}
    return out


def fmt(r: dict) -> str:
    """``mean ± ci`` of one `mean_ci` result ("–" where undefined)."""
    if r["n"] == 0 or not np.isfinite(r["mean"]):
        return "–"
    if not np.isfinite(r["ci"]):
        return f"{r['mean']:.2f}"
    return f"{r['mean']:.2f} ± {r['ci']:.2f}"


def summary_line(label: str, agg: dict, width: int = 52) -> str:
    """One console line of an aggregated row (``agg``: `aggregate`'s output): θ, μ, I_ASST on the paper's f_r,
    θ and μ on the total force, W, success and collided; the label cut or padded to ``width``."""
    keys = (("theta_deg", "θ(u_r)"), ("mu_pct", "μ(u_r)"), ("i_asst", "I(u_r)"), ("theta_deg" + TOTAL, "θ(total)"),
            ("mu_pct" + TOTAL, "μ(total)"), ("w", "W"), ("success", "success"), ("collided", "collided"))  # fmt: skip
    return f"{label[:width]:{width}s} " + "  ".join(f"{name} {fmt(agg[k])}" for k, name in keys if k in agg)


def pred_series(name: str, aux) -> np.ndarray:
    """The recorded predictions of one episode (its ``series.aux``) as (T, F, 3) positions (F = 1 for
    one-step estimators, F = 0 for methods without a prediction)."""
    if name in ("cremer",):
        return np.asarray(aux)[:, None, :]
    if name == "ma_cheng":
        return np.asarray(aux[0])[:, None, :]
    if name in ("franceschi", "dtrt"):
        return np.asarray(aux[1])  # the human forecast (aux = (Ŷ_r, Ŷ_h), `controllers.forecast_dcgt`)
    return np.zeros((np.asarray(aux).shape[0] if np.ndim(aux) else 0, 0, 3))


def scene_record(name: str, ep: episode.Episode, i: int = 0) -> dict:
    """Episode ``i`` of a batched numpy Episode as the flat dict of arrays `plot_fig5` draws (time series
    t, x, f_h, f_r (total), f_r_paper, kappa, x_ref, guiding, pred; the scene's obstacles, start and goal)."""
    s = jax.tree.map(lambda a: np.asarray(a[i]), ep.series)
    sc = jax.tree.map(lambda a: np.asarray(a[i]), ep.scene)
    return dict(
        t=s.t, x=s.x, f_h=s.f_h, f_r=s.f_r, f_r_paper=s.f_r_paper, kappa=s.kappa, x_ref=s.x_ref, guiding=s.guiding,
        pred=pred_series(name, s.aux).astype(np.float32),
        obstacle_pos=sc.obstacles.pos, obstacle_top=sc.obstacles.top, obstacle_radius=sc.obstacles.radius,
        obstacle_active=sc.obstacles.active, start=sc.task.start, goal=sc.task.goal,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------------
# running episodes
# --------------------------------------------------------------------------------------------------------


def method_runner(sim_cfg: C.SimConfig, method: Method, backend: str, params_axes=None) -> runner.Runner:
    """The batched runner (`sim.runner.make_runner`) of ``method``'s controller on ``backend``."""
    return runner.make_runner(sim_cfg, method.controller, backend, params_axes)


def method_fingerprint(method: Method, sim_cfg: C.SimConfig, **extra) -> str:
    """What a chunk of a method's closed-loop episodes depends on (`resumable.fingerprint`): the method's
    identity (frozen description, configurations, checkpoint content hash), the simulator configuration and
    ``extra`` (a file holding `episode_metrics` output passes ``metrics=METRICS_VERSION``)."""
    return resumable.fingerprint({"method": method.identity(), "sim": sim_cfg, **extra})


def scene_keys(seed: int, n: int) -> jax.Array:
    """(n,) episode keys: scene i from ``fold_in(key(seed), i)`` (same obstacles, human and sensor noise for
    every method)."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


__all__ = [
    "ASSIST",
    "ASSIST_FIELDS",
    "BASIS",
    "FIELDS",
    "METRICS_VERSION",
    "PAPER",
    "PERCENT",
    "TOTAL",
    "aggregate",
    "assistance",
    "both_bases",
    "episode_metrics",
    "fmt",
    "summary_line",
    "force_roughness",
    "mean_ci",
    "method_fingerprint",
    "method_runner",
    "pred_series",
    "scene_keys",
    "scene_record",
]
