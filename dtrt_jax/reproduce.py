"""`dtrt reproduce`: run every experiment in order and write ``results/index.md`` (issue 8 item 5).

Each stage is one experiment script of ``experiments/`` run as its own process (so one failing stage does not
stop the others, and each gets a fresh JAX), with its output in ``results/logs/<stage>.log``; the index page
links every table and figure the stages wrote, with each stage's wall time and status. ``--quick`` evaluates
the shipped checkpoints instead of training (the persistent compilation cache keeps re-runs fast); the full
run trains everything first (hours on a CPU; the GPU machine is the place for it).

Layering: a top-level module beside `demo.py`; it needs a source checkout (it runs ``experiments/``).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from dtrt_jax.fileio import write_text

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Stage:
    """One experiment: ``argv`` (after the Python interpreter, relative to the checkout), the files it
    writes (relative to the checkout; linked from the index), and ``needs``: files that must exist first
    (a stage whose inputs are missing is reported as skipped, naming them)."""

    name: str
    argv: tuple[str, ...]
    outputs: tuple[str, ...]
    needs: tuple[str, ...] = ()
    what: str = ""
    keep_existing: bool = False
    """skip the stage when all its outputs exist already (data that takes minutes and never changes)"""


PHRC_SEEDS = ("checkpoints/dtrt_phrc", "checkpoints/dtrt_phrc_seed0", "checkpoints/dtrt_phrc_seed2")
"""DTRT's three pHRC training seeds (the first, seed 1, chosen by closed-loop validation on scene seed 2000)"""


def _shipped_traj100k() -> list[str]:
    return [
        m
        for m in ("dtrt", "rt", "lstm_fc", "traj_transformer")
        if (ROOT / f"checkpoints/{m}_traj100k").is_dir()
    ]


def stages(quick: bool) -> list[Stage]:
    """The stages in order (``quick``: the shipped checkpoints, CPU-sized protocols)."""
    py = ("-u",)
    if quick:
        table1 = Stage(
            "table1",
            (*py, "experiments/table1_traj100k.py", "--from-checkpoints", "checkpoints", "--seeds", "0",
             "--models", *_shipped_traj100k(), "--name", "table1_shipped"),
            ("results/table1_shipped.md", "results/table1_shipped.csv", "results/fig3_predictions_shipped.png"),
            what="Table I: the shipped Traj100k checkpoints on the generated set's test split (one seed each)",
        )  # fmt: skip
    else:
        table1 = Stage(
            "table1",
            (*py, "experiments/table1_traj100k.py", "--ship", "checkpoints"),
            ("results/table1.md", "results/table1.csv", "results/fig3_predictions.png"),
            what="Table I: every model × 3 seeds trained on the generated Traj100k-style set",
        )
    record = Stage(
        "phrc_record",
        (*py, "-m", "dtrt_jax.cli", "phrc", "record"),
        ("data/phrc_impedance.npz",),
        what="the pHRC training recordings (impedance control, C MuJoCo)",
        keep_existing=True,
    )
    train = Stage(
        "phrc_train",
        (*py, "-m", "dtrt_jax.cli", "phrc", "train", "--ship", "checkpoints"),
        ("checkpoints/dtrt_phrc", "checkpoints/franceschi_phrc"),
        needs=("data/phrc_impedance.npz",),
        what="DTRT's pHRC branches and Franceschi's LSTM+FC",
    )
    rest = [
        Stage(
            "table2",
            (*py, "experiments/table2_phrc.py"),
            ("results/table2.md", "results/table2.csv", "results/fig4_phrc.png"),
            needs=("data/phrc_impedance.npz", "checkpoints/dtrt_phrc"),
            what="Table II: one-step open-loop errors and latency on held-out guided episodes",
        ),
        Stage(
            "phrc_metrics",
            (*py, "experiments/phrc_metrics.py", "--backend", "cpu", "--dtrt-dir", *PHRC_SEEDS),
            ("results/phrc_metrics.md", "results/phrc_metrics.csv", "results/fig5_phrc.png"),
            needs=("checkpoints/dtrt_phrc",),
            what="θ, I_ASST, μ, W, collisions of every method in closed loop (16 scenes on the CPU; DTRT × 3 seeds)",
        ),
        Stage(
            "sweep",
            (*py, "experiments/sweep_kappa_alpha.py", "--backend", "cpu"),
            ("results/sweep_kappa_alpha.md", "results/sweep_kappa_alpha.png"),
            needs=("checkpoints/dtrt_phrc",),
            what="κ/α role-allocation sweep (one batched program over all settings)",
        ),
        Stage(
            "differentiable_alpha",
            (*py, "experiments/differentiable_alpha.py", "--backend", "cpu"),
            ("results/differentiable_alpha.md", "results/differentiable_alpha.png"),
            needs=("checkpoints/dtrt_phrc",),
            what="dW/dα through the MJX loop vs finite differences; α tuned by gradient beside the sweep's best",
        ),
        Stage(
            "cotransport",
            (
                *py,
                "experiments/cotransport.py",
                *(("--checkpoint", "checkpoints/dtrt_cotransport") if quick else ()),
            ),
            ("results/cotransport.md", "results/fig6_cotransport.png"),
            what="co-transportation with a change of goal (Fig. 6)",
        ),  # fmt: skip
        Stage(
            "drawing",
            (*py, "experiments/drawing.py", *(("--checkpoint", "checkpoints/dtrt_drawing") if quick else ())),
            ("results/drawing.md", "results/fig7_drawing.png"),
            what="drawing: circle, then the human's pentagram (Fig. 7)",
        ),  # fmt: skip
    ]
    return [table1, record, *rest] if quick else [table1, record, train, *rest]


def run_stage(stage: Stage, log_dir: Path, runner: Callable | None = None) -> dict:
    """Run one stage with its output in ``log_dir/<name>.log``: {name, status, seconds, log, outputs}."""
    missing = [n for n in stage.needs if not (ROOT / n).exists()]
    log = log_dir / f"{stage.name}.log"
    if missing:
        return {
            "name": stage.name,
            "status": f"skipped: missing {', '.join(missing)}",
            "seconds": 0.0,
            "log": None,
        }
    if stage.keep_existing and all((ROOT / o).exists() for o in stage.outputs):
        return {"name": stage.name, "status": "kept (already recorded)", "seconds": 0.0, "log": None}
    log_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        rc = (runner or subprocess.call)(
            [sys.executable, *stage.argv], cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT
        )
    dt = time.perf_counter() - t0
    return {
        "name": stage.name,
        "status": "ok" if rc == 0 else f"failed (exit {rc})",
        "seconds": dt,
        "log": str(log),
    }


def index_page(
    records: list[dict], by_name: dict[str, Stage], quick: bool, total_s: float, results: Path
) -> str:
    """The markdown of ``results/index.md`` (links relative to ``results``)."""

    def link(path: str) -> str:
        p = ROOT / path
        rel = os.path.relpath(p, results)
        return f"[{Path(path).name}]({rel})" if p.exists() else f"{Path(path).name} (missing)"

    lines = [
        "# dtrt_jax results",
        "",
        f"`dtrt reproduce{' --quick' if quick else ''}`: {len(records)} stages in {total_s / 60:.1f} min on "
        f"{os.cpu_count()} CPU cores ({sys.platform}). Everything pHRC is **simulated** (MuJoCo UR5 with a "
        "simulated human); each table states its protocol and puts the paper's numbers beside ours.",
        "",
        "| stage | what | time [s] | status | outputs |",
        "|---|---|---|---|---|",
    ]
    for r in records:
        st = by_name[r["name"]]
        outs = ", ".join(link(o) for o in st.outputs)
        log = f" ([log]({os.path.relpath(r['log'], results)}))" if r.get("log") else ""
        lines.append(f"| {r['name']} | {st.what} | {r['seconds']:.0f} | {r['status']}{log} | {outs} |")
    lines += gpu_section(results)
    return "\n".join(lines) + "\n"


def gpu_section(results: Path) -> list[str]:
    """Index lines for the GPU runs kept in ``results/gpu`` (one device call of
    `experiments/phrc8_gpu_run.sh`, not re-run by this command): its tables and figures, chunks left out."""
    gpu = results / "gpu"
    files = sorted(
        f
        for f in gpu.rglob("*")
        if f.suffix in (".md", ".png") and not any(part.endswith("_chunks") for part in f.parts)
    )
    if not files:
        return []
    card = (
        (gpu / "gpu.txt").read_text().splitlines()[-1].split(",")[0]
        if (gpu / "gpu.txt").exists()
        else "a GPU"
    )
    links = ", ".join(f"[{f.relative_to(gpu)}]({os.path.relpath(f, results)})" for f in files)
    return [
        "",
        f"GPU runs on {card} (`experiments/phrc8_gpu_run.sh`, one device call; not re-run by this command): "
        f"{links}.",
    ]


def reproduce(
    quick: bool = True, only: tuple[str, ...] = (), progress=print, runner=None, results: Path | None = None
) -> list[dict]:
    """Run the stages (``only``: those names), print each one's time, write ``results/index.md`` (logs in
    ``results/logs``; ``results`` defaults to the checkout's results/, where the experiments write).
    ``runner(argv, cwd=, stdout=, stderr=) -> exit code`` defaults to `subprocess.call`."""
    results = ROOT / "results" if results is None else Path(results)
    if not (ROOT / "experiments").is_dir():
        raise FileNotFoundError(
            f"{ROOT / 'experiments'}: `dtrt reproduce` needs a source checkout of dtrt_jax"
        )
    all_stages = stages(quick)
    names = [s.name for s in all_stages]
    unknown = [n for n in only if n not in names]
    if unknown:
        raise ValueError(f"unknown stage(s) {unknown}; the stages are {names}")
    chosen = [s for s in all_stages if not only or s.name in only]
    records = []
    t0 = time.perf_counter()
    for i, st in enumerate(chosen, 1):
        progress(f"[{i}/{len(chosen)}] {st.name}: {st.what}")
        r = run_stage(st, results / "logs", runner)
        records.append(r)
        progress(f"[{i}/{len(chosen)}] {st.name}: {r['status']} in {r['seconds']:.0f} s")
    total = time.perf_counter() - t0
    page = index_page(records, {s.name: s for s in all_stages}, quick, total, results)
    write_text(results / "index.md", page)
    progress(f"wrote {results / 'index.md'} ({total / 60:.1f} min)")
    return records
