"""The final pHRC table (docs/selection-rule.md): the shipped loop chosen by the committed rule, the
paper-faithful loop beside it, and every baseline, each in both scenarios, on scenes no tuning or selection saw.

1. **Selection** (`phrc.selection`, seed `selection.SELECTION_SEED`, `selection.SELECTION_SCENES` scenes):
   the candidates are the learned DTRT rows (`phrc_ablation.learned_rows`) of every ablation report given in
   ``--candidates`` (the shipped branches', the teach-mode protocol variants', the iterative rounds'), each
   named ``<checkpoint dir name>/<row>``; a row whose human branch was trained on the simulator's x_h
   (its checkpoint's ``meta.json`` target) is privileged, never eligible. The fallback is the paper-faithful
   loop (measured arm state, K_v 0) with the shipped branches (``--dtrt-dir``).
2. **The table** (seed `selection.FINAL_SEED`, `selection.FINAL_SCENES` scenes): the chosen row and the
   paper-faithful row, rebuilt exactly as the ablation built them (`phrc_ablation.build`), and the baselines
   (`controllers.catalog`: impedance, Cremer, Ma & Cheng, Franceschi), each in both scenarios — the simulated
   human guiding only while detouring (``detour``) and along the whole path (``full_time``,
   `HumanConfig.full_time`) — so that every ranking compares one task. θ, I_ASST, μ on the paper's f_r (u_r)
   and on the total robot force, W, success, collided (`phrc.closed_loop.FIELDS`).
3. **The goal** with u_r, stated for the chosen row in each scenario: θ ≤ 76.4°, I_ASST ≥ 1.5 N, μ ≥ 61.8 %,
   W ≤ 3.5 J, success ≥ 99 %, collided ≤ 0.5 %, and ahead of Franceschi and Ma & Cheng (lower θ, higher
   I_ASST and μ, in the same scenario).

Writes ``<results>/phrc_final.md|json|png`` and ``<results>/phrc_selection.json``; chunked and resumable under
``<out>/phrc_final_chunks`` (a fingerprint of each row's configuration, checkpoints and the simulator).

    python experiments/phrc_final.py --select-only                      # the choice, from the reports on disk
    python experiments/phrc_final.py --backend cpu                      # 1024 scenes x 12 rows (C MuJoCo)
    python experiments/phrc_final.py --n 64 --out /tmp/final --results /tmp/final   # a quick look
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import tyro

from dtrt_jax import config as C
from dtrt_jax.controllers import catalog
from dtrt_jax.fileio import enable_compilation_cache, read_json_object, write_text
from dtrt_jax.phrc import chunked, closed_loop, selection
from dtrt_jax.sim import runner
from dtrt_jax.training import checkpoint
from experiments import phrc_ablation as A

SCENARIOS = {
    "detour": "human guiding only while detouring",
    "full_time": "human guiding along the whole path",
}
"""scenario name -> description (`HumanConfig.full_time` False / True)"""
BASELINES = ("impedance", "cremer", "ma_cheng", "franceschi")
GOAL = (
    ("theta_deg", "<=", 76.4),
    ("i_asst", ">=", 1.5),
    ("mu_pct", ">=", 61.8),
    ("w", "<=", 3.5),
    ("success", ">=", selection.SUCCESS_MIN),
    ("collided", "<=", selection.COLLIDED_MAX),
)
"""(field, relation, bound) of the goal on the paper's f_r (the paper's DTRT, docs/design.md §9; the bar)"""
AHEAD_OF = ("franceschi", "ma_cheng")
CHUNKS = "phrc_final_chunks"


@dataclasses.dataclass(frozen=True)
class Config(chunked.ChunkedConfig):
    n: int = selection.FINAL_SCENES
    chunk: int = 128
    seed: int = selection.FINAL_SEED
    """scene seed of the table (no tuning, selection or earlier result used it)"""
    duration: float = 10.0
    candidates: tuple[Path, ...] = (
        Path("results/phrc_ablation.json"),
        Path("results/phrc_protocol/arm/phrc_ablation.json"),
        Path("results/phrc_protocol/eq13/phrc_ablation.json"),
        Path("results/phrc_protocol/x_h/phrc_ablation.json"),
        Path("results/phrc_dagger_rows/phrc_ablation.json"),
    )
    """ablation reports (`experiments/phrc_ablation.py`) whose learned DTRT rows compete; a missing file is
    reported and left out"""
    dtrt_dir: Path = Path("checkpoints/dtrt_phrc")
    """the shipped branches: the paper-faithful fallback's"""
    ma_cheng_dir: Path = Path("checkpoints/ma_cheng_phrc")
    franceschi_dir: Path = Path("checkpoints/franceschi_phrc")
    scenarios: tuple[str, ...] = tuple(SCENARIOS)
    baselines: tuple[str, ...] = BASELINES
    results: Path = Path("results")
    """folder of phrc_final.md|json|png and phrc_selection.json"""
    out: Path = Path("results")
    select_only: bool = False
    """write the selection and stop"""
    kinds: tuple[str, ...] = ("chosen", "faithful", "baseline")
    """which rows to run: the chosen loop, the paper-faithful loop, the baselines (the others are only read
    from the chunks on disk: the baselines and the paper-faithful loop do not depend on the selection)"""
    aggregate_only: bool = False
    """the table from the chunks on disk, nothing run"""

    def check(self) -> None:
        super().check()
        bad = [s for s in self.scenarios if s not in SCENARIOS]
        if bad:
            C.refuse(self, "scenarios", f"unknown {bad}; known: {list(SCENARIOS)}")
        bad = [k for k in self.kinds if k not in ("chosen", "faithful", "baseline")]
        if bad:
            C.refuse(self, "kinds", f"unknown {bad}; known: chosen, faithful, baseline")
        for b in self.baselines:
            if b not in BASELINES:
                C.refuse(self, "baselines", f"unknown {b!r}; known: {list(BASELINES)}")
        if self.seed == selection.SELECTION_SEED:
            C.refuse(
                self,
                "seed",
                f"is the selection's seed {selection.SELECTION_SEED}: the table needs fresh scenes",
            )


# --------------------------------------------------------------------------------------------------------
# selection over the ablation reports
# --------------------------------------------------------------------------------------------------------


class Candidate(NamedTuple):
    """A learned DTRT row of one ablation report."""

    name: str
    """``<checkpoint dir name>/<row name>``"""
    variant: A.Variant
    dtrt_dir: Path
    """the branches' directory (``robot/``, ``human/``)"""
    privileged: bool
    """the human branch was trained on the simulator's x_h"""
    aggregate: dict


def human_target(dtrt_dir: Path) -> str:
    """The human branch's training target, its checkpoint meta's ``data.target`` (written by
    `training.estimators` from `PHRCWindowConfig.target`; "arm" where the meta names none, as before that
    field existed)."""
    data = checkpoint.read_meta(Path(dtrt_dir) / "human").get("data")
    return str(data.get("target", "arm")) if isinstance(data, dict) else "arm"


def candidates_of(report: dict, path: Path) -> list[Candidate]:
    """The learned DTRT rows of one ablation report (``path`` names it in errors). The report must have run on
    the selection's scenes (seed and count of `phrc.selection`)."""
    cfg = report.get("meta", {}).get("config", {})
    seed, n = cfg.get("seed"), cfg.get("n")
    if seed != selection.SELECTION_SEED or n != selection.SELECTION_SCENES:
        raise ValueError(
            f"{path}: ran on seed {seed}, {n} scenes; the selection uses seed {selection.SELECTION_SEED}, "
            f"{selection.SELECTION_SCENES} scenes"
        )
    d = Path(cfg["dtrt_dir"])
    privileged = human_target(d) == "x_h"
    out = []
    for r in A.learned_rows(report["rows"]):
        v = A.Variant(**{k: r["variant"][k] for k in r["variant"] if k in A.Variant.__dataclass_fields__})
        out.append(Candidate(f"{d.name}/{r['name']}", v, d, privileged, r["aggregate"]))
    return out


def gather(paths: tuple[Path, ...], log=print) -> tuple[list[Candidate], list[str]]:
    """Every report's candidates (`candidates_of`) and the reports not found."""
    cands, missing = [], []
    for p in paths:
        if not Path(p).exists():
            missing.append(str(p))
            log(f"selection: {p} not found, left out")
            continue
        report = read_json_object(p, "ablation report (experiments/phrc_ablation.py's JSON)")
        rows = report.get("rows")
        if not isinstance(rows, list):
            raise ValueError(f"{p}: not an ablation report: 'rows' is {type(rows).__name__}, expected a list")
        cands += candidates_of(report, Path(p))
    return cands, missing


def choose(cands: list[Candidate], shipped_dir: Path) -> tuple[selection.Selection, Candidate, Candidate]:
    """`phrc.selection.select` over ``cands``: (the outcome, the chosen row, the paper-faithful row, i.e. the
    fallback `selection.PAPER_FAITHFUL` with the shipped branches ``shipped_dir``)."""
    faithful = f"{Path(shipped_dir).name}/{selection.PAPER_FAITHFUL}"
    by = {c.name: c for c in cands}
    if faithful not in by:
        raise ValueError(
            f"selection: the paper-faithful row {faithful!r} is not among the candidates {sorted(by)}"
        )
    sel = selection.select([selection.Candidate(c.name, c.privileged, c.aggregate) for c in cands], faithful)
    return sel, by[sel.chosen], by[faithful]


# --------------------------------------------------------------------------------------------------------
# the rows of the table
# --------------------------------------------------------------------------------------------------------


def scenario_sim(scenario: str, base: C.SimConfig) -> C.SimConfig:
    return dataclasses.replace(base, human=dataclasses.replace(base.human, full_time=scenario == "full_time"))


def dtrt_row(c: Candidate, scenario: str, cfg: Config):
    """(sim config, compute factory, fingerprint) of a DTRT row, built as the ablation built it."""
    sim_cfg = scenario_sim(
        scenario, C.sim_preset(c.variant.world, C.SimConfig(duration=cfg.duration, record_series=True))
    )
    dt = 1.0 / sim_cfg.control_hz
    acfg = A.Config(n=cfg.n, chunk=cfg.chunk, seed=cfg.seed, duration=cfg.duration, dtrt_dir=c.dtrt_dir,
                    rows=(), backend=cfg.backend)  # fmt: skip
    ctrl, params, options, files = A.build(c.variant, acfg, dt)
    fp = A.row_fingerprint(c.variant, acfg, sim_cfg, files)

    def make():
        run = runner.make_runner(sim_cfg, ctrl, runner.resolve_backend(cfg.backend), options=options)
        return lambda keys: run.avoid(keys, params)

    return sim_cfg, make, fp


def baseline_row(name: str, scenario: str, cfg: Config):
    """(sim config, compute factory, fingerprint) of a baseline in ``scenario``."""
    sim_cfg = scenario_sim(scenario, C.SimConfig(duration=cfg.duration, record_series=True))
    ck = {"ma_cheng": cfg.ma_cheng_dir, "franceschi": cfg.franceschi_dir}.get(name)
    method = catalog.make_method(name, seed=cfg.seed, checkpoint=ck)
    fp = closed_loop.method_fingerprint(
        method, sim_cfg, n=cfg.n, chunk=cfg.chunk, metrics=closed_loop.METRICS_VERSION
    )

    def make():
        run = closed_loop.method_runner(sim_cfg, method, runner.resolve_backend(cfg.backend))
        return lambda keys: run.avoid(keys, method.params)

    return sim_cfg, make, fp


def rows_of(cfg: Config, chosen: Candidate, faithful: Candidate) -> list[dict]:
    """Every row of the table: {tag, label, kind, scenario, build} (build -> (sim, make, fingerprint))."""

    def label(role: str, c: Candidate) -> str:
        return f"DTRT, {role}: {c.variant.label.removeprefix('DTRT, ')} (`{c.name}`)"

    dtrt = [("chosen", chosen, label("shipped loop", chosen))]
    if faithful.name != chosen.name:
        dtrt.append(("faithful", faithful, label("paper-faithful loop", faithful)))
    rows = []
    for s in cfg.scenarios:
        for kind, c, label in dtrt:
            rows.append({"tag": f"{s}__{c.name.replace('/', '__')}", "label": label, "kind": kind, "method": "dtrt", "scenario": s,
                         "build": lambda c=c, s=s: dtrt_row(c, s, cfg)})  # fmt: skip
        for b in cfg.baselines:
            rows.append({"tag": f"{s}__{b}", "label": catalog.LABELS[b], "kind": "baseline", "method": b, "scenario": s,
                         "build": lambda b=b, s=s: baseline_row(b, s, cfg)})  # fmt: skip
    return rows


def run_row(row: dict, cfg: Config, deadline, log=print) -> None:
    sim_cfg, make, fp = row["build"]()
    dt = 1.0 / sim_cfg.control_hz
    keys = closed_loop.scene_keys(cfg.seed, cfg.n)
    avoid = None

    def compute(start, idx):
        nonlocal avoid
        if avoid is None:
            avoid = make()
        return closed_loop.episode_metrics(avoid(keys[idx]), dt)

    chunked.run_chunked(cfg, CHUNKS, row["tag"], fp, compute, deadline, lambda m: log(f"{row['tag']}: {m}"))


# --------------------------------------------------------------------------------------------------------
# goal and ranking (pure, on aggregates)
# --------------------------------------------------------------------------------------------------------


def goal_check(agg: dict) -> list[tuple[str, str, float, float, bool]]:
    """(field, relation, bound, mean, met) per `GOAL` entry."""
    out = []
    for k, rel, bound in GOAL:
        m = float(agg[k]["mean"])
        met = bool(np.isfinite(m) and (m <= bound if rel == "<=" else m >= bound))
        out.append((k, rel, bound, m, met))
    return out


def ahead(dtrt: dict, other: dict) -> dict[str, bool]:
    """Whether DTRT is ahead of ``other`` on each headline metric (means, u_r): θ lower, I_ASST and μ higher."""
    m = lambda a, k: float(a[k]["mean"])  # noqa: E731
    return {
        "theta_deg": m(dtrt, "theta_deg") < m(other, "theta_deg"),
        "i_asst": m(dtrt, "i_asst") > m(other, "i_asst"),
        "mu_pct": m(dtrt, "mu_pct") > m(other, "mu_pct"),
    }


# --------------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------------


def selection_report(sel: selection.Selection, cands: list[Candidate], missing: list[str]) -> dict:
    return {
        "rule": "docs/selection-rule.md (phrc.selection)",
        "seed": selection.SELECTION_SEED,
        "scenes": selection.SELECTION_SCENES,
        "chosen": sel.chosen,
        "reason": sel.reason,
        "ranking": list(sel.ranking),
        "refused": sel.refused,
        "candidates": [
            {
                "name": c.name,
                "label": c.variant.label,
                "dtrt_dir": str(c.dtrt_dir),
                "privileged": c.privileged,
                **{
                    k: c.aggregate[k]["mean"]
                    for k in ("theta_deg", "i_asst", "mu_pct", "w", "success", "collided")
                },
            }
            for c in cands
        ],  # fmt: skip
        "reports_missing": missing,
    }


def markdown(rows: list[dict], meta: dict, sel: dict) -> str:
    F = closed_loop.FIELDS
    L = ["# The final pHRC table (simulation)", "", meta["description"], ""]
    for s in meta["scenarios"]:
        L += [f"## Scenario `{s}`: {SCENARIOS[s]}", "", "| row | episodes | " + " | ".join(lab for _, lab in F) + " |",
              "|" + "---|" * (len(F) + 2)]  # fmt: skip
        for r in (r for r in rows if r["scenario"] == s):
            L.append(
                f"| {r['label']} | {r['episodes']} | "
                + " | ".join(closed_loop.fmt(r["aggregate"][k]) for k, _ in F)
                + " |"
            )
        L.append("")
    L += ["Paper (real UR5; its f_r is the virtual robot effort: compare with the u_r columns):", "",
          "| method | θ(u_r) [deg] | I_ASST(u_r) [N] | μ(u_r) [%] | W [J] |", "|---|---|---|---|---|"]  # fmt: skip
    for n, p in closed_loop.PAPER.items():
        L.append(
            f"| {catalog.LABELS[n]} | "
            + " | ".join(str(p.get(k, "–")) for k in ("theta_deg", "i_asst", "mu_pct", "w"))
            + " |"
        )
    L += ["", "## Selection", "",
          f"Rule: {sel['rule']}, on {sel['scenes']} scenes of seed {sel['seed']}. Chosen: **`{sel['chosen']}`** — "
          f"{sel['reason']}. Candidates: {len(sel['candidates'])}; eligible, best first: "
          + (", ".join(f"`{n}`" for n in sel["ranking"]) or "none") + ".", ""]  # fmt: skip
    refused = sel["refused"]
    if refused:
        L += ["Refused: " + "; ".join(f"`{k}` ({v})" for k, v in refused.items()) + ".", ""]
    L += ["## The goal (u_r), for the shipped loop", ""]
    for g in meta["goal"]:
        checks = ", ".join(
            f"{k} {m:.2f} {rel} {b:g} {'met' if ok else 'missed'}" for k, rel, b, m, ok in g["checks"]
        )
        vs = "; ".join(f"vs {catalog.LABELS[o]}: " + ", ".join(f"{k} {'ahead' if a else 'behind'}" for k, a in d.items())
                       for o, d in g["ahead"].items())  # fmt: skip
        L.append(
            f"- `{g['scenario']}`: {'**goal met**' if g['met'] else '**goal missed**'} — {checks}. {vs}."
        )
    L += ["", "Rows not run: " + (", ".join(meta["skipped"]) or "none") + ".", ""]
    return "\n".join(L)


def plot(rows: list[dict], scenarios: list[str], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dtrt_jax.plots import save_figure

    keys = (
        ("theta_deg", "θ(u_r) [deg]"),
        ("i_asst", "I_ASST(u_r) [N]"),
        ("mu_pct", "μ(u_r) [%]"),
        ("w", "W [J]"),
    )
    paper = closed_loop.PAPER["dtrt"]
    fig, axes = plt.subplots(len(scenarios), 4, figsize=(18, 2.2 + 0.9 * len(rows)), squeeze=False)
    for i, s in enumerate(scenarios):
        rs = [r for r in rows if r["scenario"] == s]
        y = np.arange(len(rs))
        for j, (k, lab) in enumerate(keys):
            ax = axes[i, j]
            m = [r["aggregate"][k]["mean"] for r in rs]
            ci = [r["aggregate"][k]["ci"] for r in rs]
            ax.barh(y, m, xerr=ci, color=["C0" if r["method"] == "dtrt" else "C7" for r in rs])
            if k + closed_loop.TOTAL in rs[0]["aggregate"]:
                ax.plot(
                    [r["aggregate"][k + closed_loop.TOTAL]["mean"] for r in rs],
                    y,
                    "k|",
                    ms=9,
                    label="total force",
                )
            ax.axvline(paper[k], color="k", ls="--", lw=1, label="paper, DTRT")
            ax.set_title(f"{lab} — {s}", fontsize=9)
            ax.set_yticks(y, [r["label"][:48] for r in rs] if j == 0 else [""] * len(rs), fontsize=7)
            ax.invert_yaxis()
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        "Final pHRC table (simulated avoid scenes, mean ± 95% CI on the paper's f_r, u_r; | total force)"
    )
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def run(cfg: Config) -> dict:
    enable_compilation_cache(cfg.cache)
    cands, missing = gather(cfg.candidates)
    sel, chosen, faithful = choose(cands, cfg.dtrt_dir)
    sel_rep = selection_report(sel, cands, missing)
    write_text(cfg.results / "phrc_selection.json", json.dumps(sel_rep, indent=1, default=str))
    print(f"selection: {sel.chosen} — {sel.reason}")
    if cfg.select_only:
        return {"selection": sel_rep}
    from dtrt_jax import resumable

    deadline = resumable.Deadline(cfg.deadline_s)
    rows, skipped = [], []
    for row in rows_of(cfg, chosen, faithful):
        if not cfg.aggregate_only and row["kind"] in cfg.kinds:
            run_row(row, cfg, deadline)
        per = chunked.load_chunked(cfg.out, CHUNKS, row["tag"], cfg.seed)
        if per is None or per["index"].size < cfg.n:
            skipped.append(f"{row['tag']} (chunks missing)")
            continue
        rows.append({k: row[k] for k in ("tag", "label", "kind", "method", "scenario")}
                    | {"episodes": int(per["index"].size), "seconds": per["seconds"], "aggregate": closed_loop.aggregate(per)})  # fmt: skip
    goal = []
    for s in cfg.scenarios:
        by = {r["method"] if r["kind"] == "baseline" else r["kind"]: r for r in rows if r["scenario"] == s}
        if "chosen" not in by:
            continue
        checks = goal_check(by["chosen"]["aggregate"])
        vs = {o: ahead(by["chosen"]["aggregate"], by[o]["aggregate"]) for o in AHEAD_OF if o in by}
        met = (
            all(c[-1] for c in checks)
            and all(all(d.values()) for d in vs.values())
            and len(vs) == len(AHEAD_OF)
        )
        goal.append({"scenario": s, "checks": checks, "ahead": vs, "met": met})
    backend = runner.resolve_backend(cfg.backend)
    meta = {
        "description": (
            f"{cfg.n} random avoid scenes per row (seed {cfg.seed}, {cfg.duration:g} s each; no tuning or selection "
            f"saw them), the same for every row; {backend} backend on {jax.devices()[0].device_kind} "
            f"({os.cpu_count()} cores). Mean ± 95% CI (Student t). θ, I_ASST, μ over the human-guided samples with "
            f"|f_h| > 1 N and |f_r| > 0.1 N, on two definitions of f_r: {closed_loop.BASIS} W over the whole "
            "episode (applied force). Each method runs in both scenarios."
        ),
        "scenarios": list(cfg.scenarios),
        "config": dataclasses.asdict(cfg),
        "goal": goal,
        "skipped": skipped,
        "machine": {"device": str(jax.devices()[0]), "platform": platform.platform(), "jax": jax.__version__},
    }
    report = {"meta": meta, "selection": sel_rep, "paper": closed_loop.PAPER, "rows": rows}
    write_text(cfg.results / "phrc_final.json", json.dumps(report, indent=1, default=str))
    write_text(cfg.results / "phrc_final.md", markdown(rows, meta, sel_rep))
    if rows:
        try:
            print("wrote", plot(rows, [s for s in cfg.scenarios if any(r["scenario"] == s for r in rows)],
                                cfg.results / "phrc_final.png"))  # fmt: skip
        except ImportError as e:
            print(f"figure skipped ({e})")
    for r in rows:
        print(closed_loop.summary_line(f"{r['scenario']:9s} {r['label']}", r["aggregate"], 60))
    return report


if __name__ == "__main__":
    run(tyro.cli(Config))
