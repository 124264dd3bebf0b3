"""`dtrt demo`: a quick end-to-end run on built-in defaults (CPU, minutes). Impure shell, like the CLI.

1. generates a small Traj100k-style set (a seed the shipped models were not trained on),
2. prints its statistics and the reference predictors' errors,
3. evaluates the shipped DTRT checkpoint (``checkpoints/dtrt_traj100k``) on its test windows, when present,
4. writes ``stats.json``, ``trajectories.png`` and ``predictions.png`` to the output folder.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from dtrt_jax import config as C
from dtrt_jax.fileio import enable_compilation_cache, write_text

SHIPPED = Path(__file__).resolve().parent.parent / "checkpoints"


def run_demo(out: Path, n: int, seed: int, console, checkpoints: Path = SHIPPED) -> dict:
    import jax
    import numpy as np
    from rich.table import Table

    from dtrt_jax import plots
    from dtrt_jax.data import traj100k
    from dtrt_jax.training import evaluate, predictor

    enable_compilation_cache()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    times = {}

    t0 = time.perf_counter()
    gen = dataclasses.replace(C.Traj100kGeneratorConfig(), n=n, seed=seed)
    console.print(f"[bold]1/4[/] generating {n} Traj100k-style trajectories (seed {seed})")
    ts = traj100k.generate(gen)
    traj100k.save(out / "traj100k_demo.npz", ts)
    times["generate_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    console.print("[bold]2/4[/] statistics and reference predictors (RT protocol, 10 Hz, 8 -> 12)")
    report = evaluate.data_report(ts, C.WindowConfig())
    console.print(evaluate.format_data_report(report, title="(demo set)"))
    times["stats_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    ck = Path(checkpoints) / "dtrt_traj100k"
    if (ck / "meta.json").exists():
        console.print(f"[bold]3/4[/] evaluating the shipped DTRT checkpoint {ck}")
        r = evaluate.evaluate_checkpoint(ck, ts)
        report["dtrt"] = r
        table = Table(title=f"DTRT (shipped) on the demo set: {r['n_windows']} test windows")
        for col in ("predictor", "ADE mm", "FDE mm"):
            table.add_column(col, justify="right" if col != "predictor" else "left")
        for name, v in report["reference_predictors"].items():
            table.add_row(name, f"{v['ade_mm']:.2f}", f"{v['fde_mm']:.2f}")
        for name in ("most_likely", "best_of_20"):
            table.add_row(f"DTRT {name}", f"{r[name]['ade_mm']:.2f}", f"{r[name]['fde_mm']:.2f}")
        console.print(table)
        fns, params, meta = predictor.load_params(ck)
        ds = evaluate.dataset_from_file(ts, C.from_dict(C.WindowConfig, meta["window_config"]))
        idx = np.linspace(0, ds.test.n - 1, 6).astype(int)
        w = jax.tree.map(lambda x: x[idx], ds.test)
        ml = np.asarray(fns.most_likely(params, w.history()))
        samples = np.asarray(fns.sample(params, w.history(), jax.random.key(0), 20))
        plots.plot_prediction_grid(w, ml, samples, out / "predictions.png", title="DTRT on demo test windows")
    else:
        console.print(f"[bold]3/4[/] no shipped checkpoint at {ck}: skipping the model evaluation")
    times["model_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    console.print("[bold]4/4[/] plotting sample trajectories")
    fig = plots.plot_trajectories(ts, out / "trajectories.png")
    times["plot_s"] = time.perf_counter() - t0

    report["stage_times_s"] = times
    report["generator_config"] = dataclasses.asdict(gen)
    write_text(out / "stats.json", json.dumps(report, indent=2))
    console.print(f"wrote {out / 'stats.json'}, {fig}, {out / 'traj100k_demo.npz'}")
    return report
