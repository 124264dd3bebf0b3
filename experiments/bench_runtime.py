"""Latency of one online-estimator call (`runtime.step`) at batch 1: the 100 Hz sample -> (Ŷ_r, Ŷ_h, κ, Y_ref,
f_r, x_cmd), including the DCGT gains. Calls alternate between forecasting ticks (both branches run: every
second call at 50 Hz) and control-only ticks; both kinds are timed separately, with the per-axis closed-form
gains (default) and the general structured-doubling CARE solver.

    python experiments/bench_runtime.py                      # -> results/bench_runtime_cpu.json
    python experiments/bench_runtime.py --tag _gpu            # on a GPU machine

Each call is ``jax.block_until_ready(step(params, state, x, xd, f_h))`` on a jit-compiled step with inputs
already on the device (as a robot driver would pass numpy arrays: the host->device copy is included when
``--numpy-inputs``). Statistics over N calls after a warm-up: median, mean, p95, p99, max.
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

from dtrt_jax import config as C
from dtrt_jax import runtime
from dtrt_jax.fileio import enable_compilation_cache, write_text


def bench(rt, params, n: int, numpy_inputs: bool) -> dict:
    step = jax.jit(rt.step)
    x0 = np.array([0.45, -0.40, 0.25], np.float32)
    state = rt.init(x0)
    t = np.arange(n + 20) * rt.dt
    xs = (x0 + np.stack([0 * t, 0.1 * t, 0.02 * np.sin(t)], 1)).astype(np.float32)
    fs = np.stack([5 * np.sin(2 * t), 2 * np.cos(t), 3 + 0 * t], 1).astype(np.float32)
    xd = np.zeros(3, np.float32)
    conv = (lambda a: a) if numpy_inputs else jnp.asarray
    xs_in = [conv(v) for v in xs]
    fs_in = [conv(v) for v in fs]
    xd_in = conv(xd)
    for k in range(20):  # compile (init's state, then a returned, device-committed one) + warm-up
        state, out = step(params, state, xs_in[k], xd_in, fs_in[k])
    jax.block_until_ready(out)
    times, pred = [], []
    for k in range(20, n + 20):
        t0 = time.perf_counter()
        state, out = step(params, state, xs_in[k], xd_in, fs_in[k])
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
        pred.append(bool(out.predicted))
    ts = np.asarray(times) * 1e3
    pred = np.asarray(pred)

    def stats(a):
        return {
            "median_ms": float(np.median(a)),
            "mean_ms": float(a.mean()),
            "p95_ms": float(np.percentile(a, 95)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
            "n": int(a.size),
        }

    return {"all": stats(ts), "forecast_calls": stats(ts[pred]), "control_only_calls": stats(ts[~pred])}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default="checkpoints/dtrt_phrc")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--numpy-inputs", action="store_true", help="pass numpy arrays (host->device copy timed)")
    ap.add_argument("--out", default="results")
    ap.add_argument("--tag", default="_cpu")
    a = ap.parse_args(argv)
    enable_compilation_cache()
    rows = {}
    for solver in ("diagonal", "general"):
        cfg = C.RuntimeConfig(dcgt=dataclasses.replace(C.DCGTConfig(), solver=solver))
        rt, params = runtime.load_runtime(a.checkpoint, cfg)
        rows[solver] = bench(rt, params, a.n, a.numpy_inputs)
    report = {
        "what": "runtime.step latency at batch 1 (one 100 Hz sample incl. DCGT gains; forecasts every 2nd call)",
        "checkpoint": a.checkpoint,
        "numpy_inputs": a.numpy_inputs,
        "results": rows,
        "device": str(jax.devices()[0]),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
    }
    print(f"runtime.step, batch 1, {report['device']} ({os.cpu_count()} cores), {a.n} calls")
    print(f"{'solver':10s} {'calls':20s} {'median':>8s} {'mean':>8s} {'p95':>8s} {'p99':>8s} {'max':>8s}  ms")
    for solver, r in rows.items():
        for kind in ("all", "forecast_calls", "control_only_calls"):
            s = r[kind]
            print(
                f"{solver:10s} {kind:20s} {s['median_ms']:8.3f} {s['mean_ms']:8.3f} {s['p95_ms']:8.3f} "
                f"{s['p99_ms']:8.3f} {s['max_ms']:8.3f}"
            )
    path = write_text(Path(a.out) / f"bench_runtime{a.tag}.json", json.dumps(report, indent=2))
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    main()
