"""`dtrt reproduce`: run every experiment in order and write ``results/index.md``.

Each stage is an experiment's ``run(Config(...))`` (an ``experiments/`` module) or a library recipe (the pHRC
recordings and estimators, `config.RecordRecipe`, `config.TrainRecipe`), imported and called with a typed
configuration, in a fresh process of its own (``multiprocessing`` spawn:
one failing stage does not stop the others, and each gets a fresh JAX), its output in
``results/logs/<stage>.log``; the index page links every table and figure the stages wrote, with each
stage's wall time and status. ``--quick`` evaluates the shipped checkpoints instead of training (the
persistent compilation cache keeps re-runs fast); the full run trains everything first (hours on a CPU; the
GPU machine is the place for it). The experiments are the ``experiments`` package, installed beside
``dtrt_jax``; the stages read and write paths relative to the checkout (checkpoints/, data/, results/).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import multiprocessing
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dtrt_jax import config as C
from dtrt_jax import console
from dtrt_jax.fileio import write_text

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class Stage:
    """One experiment: ``target`` ("module:function", called with ``config``; None: ``config.run()``), the
    files it writes (relative to the checkout; linked from the index), and ``needs``: files that must exist
    first (a stage whose inputs are missing is reported as skipped, naming them)."""

    name: str
    config: Any
    outputs: tuple[str, ...]
    target: str | None = None
    needs: tuple[str, ...] = ()
    what: str = ""
    keep_existing: bool = False
    """skip the stage when all its outputs exist already (data that takes minutes and never changes)"""


RELATIVE_ROBOT = "checkpoints/dtrt_phrc_relative/robot"
PHRC_SEEDS = ("checkpoints/dtrt_phrc", "checkpoints/dtrt_phrc_seed0", "checkpoints/dtrt_phrc_seed2")
"""DTRT's three pHRC training seeds (the first, seed 1, chosen by closed-loop validation on scene seed 2000)"""


def _shipped_traj100k() -> tuple[str, ...]:
    return tuple(
        m
        for m in ("dtrt", "rt", "lstm_fc", "traj_transformer")
        if (ROOT / f"checkpoints/{m}_traj100k").is_dir()
    )


def _experiments():
    """The experiment modules of the stages."""
    from experiments import (
        cotransport,
        differentiable_alpha,
        drawing,
        phrc_ablation,
        phrc_final,
        phrc_metrics,
        sweep_kappa_alpha,
        table1_traj100k,
        table2_phrc,
    )

    mods = (table1_traj100k, table2_phrc, phrc_metrics, phrc_ablation, phrc_final, sweep_kappa_alpha,
            differentiable_alpha, cotransport, drawing)  # fmt: skip
    return {m.__name__.rsplit(".", 1)[1]: m for m in mods}


def record_stage(recipe: C.RecordRecipe) -> None:
    """The phrc_record stage: `phrc.record.run_recipe`, its progress in the stage's log."""
    from dtrt_jax.phrc import record

    record.run_recipe(recipe, console.progress_callback("episodes"), console.console().print)


def train_stage(recipe: C.TrainRecipe) -> None:
    """The phrc_train stage: `training.estimators.run_recipe`, its progress in the stage's log."""
    from dtrt_jax.training import estimators

    estimators.run_recipe(recipe, console.console().print)


def experiment(name: str, config, outputs: tuple[str, ...], what: str, needs: tuple[str, ...] = ()) -> Stage:
    """The stage that is an experiment's ``run(config)`` (the module that defines the config's class)."""
    return Stage(name, config, outputs, target=f"{type(config).__module__}:run", needs=needs, what=what)


def stages(quick: bool) -> list[Stage]:
    """The stages in order (``quick``: the shipped checkpoints, CPU-sized protocols)."""
    ex = _experiments()
    p = Path
    if quick:
        table1 = Stage(
            "table1",
            ex["table1_traj100k"].Config(
                from_checkpoints=p("checkpoints"),
                seeds=(0,),
                models=_shipped_traj100k(),
                name="table1_shipped",
            ),
            (
                "results/table1_shipped.md",
                "results/table1_shipped.csv",
                "results/fig3_predictions_shipped.png",
            ),
            target="experiments.table1_traj100k:run",
            what="Table I: the shipped Traj100k checkpoints on the generated set's test split (one seed each)",
        )
    else:
        table1 = Stage(
            "table1",
            ex["table1_traj100k"].Config(ship=p("checkpoints")),
            ("results/table1.md", "results/table1.csv", "results/fig3_predictions.png"),
            target="experiments.table1_traj100k:run",
            what="Table I: every model × 3 seeds trained on the generated Traj100k-style set",
        )
    record = Stage(
        "phrc_record",
        C.RecordRecipe(),
        ("data/phrc_impedance.npz",),
        target="dtrt_jax.reproduce:record_stage",
        what="the pHRC training recordings (impedance control, C MuJoCo)",
        keep_existing=True,
    )
    train = Stage(
        "phrc_train",
        C.TrainRecipe(ship=p("checkpoints")),
        ("checkpoints/dtrt_phrc", "checkpoints/franceschi_phrc"),
        target="dtrt_jax.reproduce:train_stage",
        needs=("data/phrc_impedance.npz",),
        what="DTRT's pHRC branches and Franceschi's LSTM+FC",
    )
    ck = {"cotransport": "checkpoints/dtrt_cotransport", "drawing": "checkpoints/dtrt_drawing"}
    phrc = ("checkpoints/dtrt_phrc",)
    rest = [
        experiment(
            "table2", ex["table2_phrc"].Config(), ("results/table2.md", "results/table2.csv", "results/fig4_phrc.png"),
            "Table II: one-step open-loop errors and latency on held-out guided episodes",
            needs=("data/phrc_impedance.npz", "checkpoints/dtrt_phrc"),
        ),
        experiment(
            "phrc_metrics", ex["phrc_metrics"].Config(backend="cpu", dtrt_dir=tuple(p(d) for d in PHRC_SEEDS)),
            ("results/phrc_metrics.md", "results/phrc_metrics.csv", "results/fig5_phrc.png"),
            "θ, I_ASST, μ (u_r, the paper's f_r, and the total force), W, collisions of every method in closed loop (16 scenes on the CPU; DTRT × 3 seeds)",
            needs=phrc,
        ),
        experiment(
            "phrc_ablation", ex["phrc_ablation"].Config(backend="cpu", relative_robot=p(RELATIVE_ROBOT)),
            ("results/phrc_ablation.md", "results/phrc_ablation.png"),
            "why DTRT trails in simulation: one change per row of the DCGT loop, 256 scenes each",
            needs=(*phrc, RELATIVE_ROBOT),
        ),
        experiment(
            "phrc_final", ex["phrc_final"].Config(backend="cpu"),
            ("results/phrc_final.md", "results/phrc_final.png", "results/phrc_selection.json"),
            "the shipped loop (chosen by the committed rule), the paper-faithful loop and every baseline, both "
            "scenarios, on 1024 scenes no tuning or selection saw",
            needs=phrc,
        ),
        experiment(
            "sweep", ex["sweep_kappa_alpha"].Config(backend="cpu"),
            ("results/sweep_kappa_alpha.md", "results/sweep_kappa_alpha.png"),
            "κ/α role-allocation sweep (one batched program over all settings)", needs=phrc,
        ),
        experiment(
            "differentiable_alpha", ex["differentiable_alpha"].Config(backend="cpu"),
            ("results/differentiable_alpha.md", "results/differentiable_alpha.png"),
            "dW/dα through the MJX loop vs finite differences; α tuned by gradient beside the sweep's best",
            needs=phrc,
        ),
        experiment(
            "cotransport", ex["cotransport"].Config(**({"checkpoint": p(ck["cotransport"])} if quick else {})),
            ("results/cotransport.md", "results/fig6_cotransport.png"), "co-transportation with a change of goal (Fig. 6)",
        ),
        experiment(
            "drawing", ex["drawing"].Config(**({"checkpoint": p(ck["drawing"])} if quick else {})),
            ("results/drawing.md", "results/fig7_drawing.png"), "drawing: circle, then the human's pentagram (Fig. 7)",
        ),
    ]  # fmt: skip
    return [table1, record, *rest] if quick else [table1, record, train, *rest]


def _call(stage: Stage) -> None:
    """Run one stage in this process (the child's body)."""
    if stage.target is None:
        stage.config.run()
        return
    module, attr = stage.target.split(":")
    getattr(importlib.import_module(module), attr)(stage.config)


def _child(stage: Stage, log: str, cwd: str) -> None:
    os.chdir(cwd)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)  # the stage's output, C libraries' and JAX's included, goes to its log
    os.dup2(fd, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1)
    sys.stderr = os.fdopen(2, "w", buffering=1)
    try:
        with console.stop_signals_raise():  # SIGTERM, as SIGINT: the stage's temp files are removed
            _call(stage)
    except KeyboardInterrupt as e:
        n = console.signal_number(e)
        print(f"stopped by {signal.Signals(n).name}", file=sys.stderr)
        sys.stderr.flush()
        os._exit(128 + n)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if e.code is not None and not isinstance(e.code, int):
            print(e.code, file=sys.stderr)
        sys.stdout.flush()
        os._exit(code)
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def spawn(stage: Stage, log: Path) -> int:
    """Run ``stage`` in a fresh spawned process with its output in ``log``; its exit code."""
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=_child, args=(stage, str(log), str(ROOT)), name=f"dtrt-{stage.name}")
    proc.start()
    try:
        proc.join()
    except KeyboardInterrupt as e:
        # SIGINT or SIGTERM sent to this process alone (a terminal's ^C reaches the stage as well): pass it on
        # and wait until the stage has stopped, so that nothing runs on, re-parented, writing results
        stop_stage(proc, console.signal_number(e))
        raise
    return int(proc.exitcode if proc.exitcode is not None else 1)


STOP_GRACE_S = 30.0
"""how long a stage sent a stop signal may take to clean up before it is killed"""


def stop_stage(proc, signum: int) -> None:
    """Send ``signum`` to the stage process and wait for it; SIGKILL after `STOP_GRACE_S`. Further stop
    signals while waiting are ignored (the stage is stopping already)."""
    if proc.exitcode is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(proc.pid, signum)
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        proc.join(STOP_GRACE_S)
        if proc.exitcode is None:
            proc.kill()
            proc.join()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_stage(stage: Stage, log_dir: Path, runner: Callable[[Stage, Path], int] | None = None) -> dict:
    """Run one stage with its output in ``log_dir/<name>.log``: {name, status, seconds, log}. ``runner(stage,
    log) -> exit code`` defaults to `spawn`."""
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
    rc = (runner or spawn)(stage, log)
    dt = time.perf_counter() - t0
    return {
        "name": stage.name,
        "status": "ok" if rc == 0 else f"failed (exit {rc})",
        "seconds": dt,
        "log": str(log),
    }


def kept_rows(index: Path, names: list[str]) -> dict[str, str]:
    """The table rows of the stages ``names`` in an existing index page, by stage (a run with ``--only``
    rewrites its own stages' rows and keeps these)."""
    if not index.is_file():
        return {}
    rows = {}
    for line in index.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and cells and cells[0] in names:
            rows[cells[0]] = line
    return rows


def index_page(
    records: list[dict],
    by_name: dict[str, Stage],
    quick: bool,
    total_s: float,
    results: Path,
    kept: dict[str, str] | None = None,
    order: list[str] | None = None,
) -> str:
    """The markdown of ``results/index.md`` (links relative to ``results``). ``kept``: rows of stages not
    run this time, from the page before, placed with the new ones in ``order`` (the stages' order)."""

    def link(path: str) -> str:
        p = ROOT / path
        rel = os.path.relpath(p, results)
        return f"[{Path(path).name}]({rel})" if p.exists() else f"{Path(path).name} (missing)"

    kept = kept or {}
    ran = (
        f"{len(records)} stages in {total_s / 60:.1f} min"
        if not kept
        else f"{len(records)} of the {len(records) + len(kept)} stages below re-run ({total_s / 60:.1f} min; "
        "the others' rows are from earlier runs)"
    )
    lines = [
        "# dtrt_jax results",
        "",
        f"`dtrt reproduce{' --quick' if quick else ''}`: {ran} on "
        f"{os.cpu_count()} CPU cores ({sys.platform}). Everything pHRC is **simulated** (MuJoCo UR5 with a "
        "simulated human); each table states its protocol and puts the paper's numbers beside ours.",
        "",
        "| stage | what | time [s] | status | outputs |",
        "|---|---|---|---|---|",
    ]
    rows = dict(kept)
    for r in records:
        st = by_name[r["name"]]
        outs = ", ".join(link(o) for o in st.outputs)
        log = f" ([log]({os.path.relpath(r['log'], results)}))" if r.get("log") else ""
        rows[r["name"]] = f"| {r['name']} | {st.what} | {r['seconds']:.0f} | {r['status']}{log} | {outs} |"
    rank = {n: i for i, n in enumerate(order or [])}
    lines += sorted(rows.values(), key=lambda row: rank.get(row.split("|")[1].strip(), len(rank)))
    lines += gpu_section(results)
    return "\n".join(lines) + "\n"


def gpu_section(results: Path) -> list[str]:
    """Index lines for the GPU runs kept in ``results/gpu`` (device calls, not re-run by this command): its
    tables and figures, chunks left out."""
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
    return ["", f"GPU runs on {card} (device calls; not re-run by this command): {links}."]


def reproduce(
    quick: bool = True, only: tuple[str, ...] = (), progress=print, runner=None, results: Path | None = None
) -> list[dict]:
    """Run the stages (``only``: those names), print each one's time, write ``results/index.md`` (logs in
    ``results/logs``; ``results`` defaults to the checkout's results/, where the experiments write).
    ``runner(stage, log) -> exit code`` defaults to `spawn`."""
    results = ROOT / "results" if results is None else Path(results)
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
    by_name = {s.name: s for s in all_stages}
    kept = kept_rows(results / "index.md", [n for n in names if n not in {s.name for s in chosen}])
    page = index_page(records, by_name, quick, total, results, kept=kept, order=names)
    write_text(results / "index.md", page)
    progress(f"wrote {results / 'index.md'} ({total / 60:.1f} min)")
    return records
