"""`dtrt demo`: a quick end-to-end run on built-in defaults (CPU, minutes). Impure shell, like the CLI.

Generates a small Traj100k-style set, prints its statistics and the reference predictors' errors, and writes
``stats.json`` and ``trajectories.png`` to the output folder.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from dtrt_jax import config as C
from dtrt_jax.fileio import enable_compilation_cache, write_text


def run_demo(out: Path, n: int, seed: int, console) -> dict:
    from dtrt_jax import plots
    from dtrt_jax.data import traj100k
    from dtrt_jax.training import evaluate

    enable_compilation_cache()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    times = {}

    t0 = time.perf_counter()
    gen = dataclasses.replace(C.Traj100kGeneratorConfig(), n=n, seed=seed)
    console.print(f"[bold]1/3[/] generating {n} Traj100k-style trajectories (seed {seed})")
    ts = traj100k.generate(gen)
    traj100k.save(out / "traj100k_demo.npz", ts)
    times["generate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    console.print("[bold]2/3[/] statistics and reference predictors (RT protocol, 10 Hz, 8 -> 12)")
    report = evaluate.data_report(ts, C.WindowConfig())
    console.print(evaluate.format_data_report(report, title="(demo set)"))
    times["stats_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    console.print("[bold]3/3[/] plotting sample trajectories")
    fig = plots.plot_trajectories(ts, out / "trajectories.png")
    times["plot_s"] = time.perf_counter() - t0

    report["stage_times_s"] = times
    report["generator_config"] = dataclasses.asdict(gen)
    write_text(out / "stats.json", json.dumps(report, indent=2))
    console.print(f"wrote {out / 'stats.json'}, {fig}, {out / 'traj100k_demo.npz'}")
    return report
