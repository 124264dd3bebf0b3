"""Prediction latency and training throughput of the trajectory models, on whatever backend JAX uses.

    python experiments/bench_predict.py [--models dtrt rt lstm_fc traj_transformer] [--checkpoint-dir DIR]
    python experiments/bench_predict.py --models dtrt rt --calls 1000 --results /tmp/out     # GPU

    python experiments/bench_predict.py --models rt --anchor-python /path/to/torch-venv/bin/python

Training throughput uses each model's published optimiser. With ``--anchor-python`` (an interpreter with
torch, numpy and scikit-learn; torch is not a project dependency) RT's released PyTorch code is timed in the
same run on the same device by ``--anchor-script`` (``../shared/anchors/rt_bench_torch.py``), and the
port/official ratios are printed and stored (``"rt_vs_official"``).

For each model: one most-likely prediction at batch 1 (jit-compiled, after warm-up; p50/p99 over many
calls, the result fetched to the host each time, as a control loop would), the same through the
``load_predictor`` API (numpy in, numpy out), best-of-20 sampling at batch 1, throughput at batch 4096, and
training steps/s and samples/s at batch 256; beside them the floor of any batch-1 call (``"floor_b1"``: a
trivial compiled function of a (1, 8, 3) array, timed the same way), the batch-1 most likely with the
weights compiled in as constants (``"most_likely_b1_baked"``: no parameter arguments to pass), its time per
call when calls are queued and only the last is fetched (``"most_likely_b1_pipelined"``: the device's own
time when it is the bottleneck) and its compiled program's instructions by opcode (``"most_likely_b1_ops"``;
on a GPU about one kernel launch each), the same two for the weights-compiled-in program (``"_baked_"``),
the baked program fed one packed array instead of the History's five (``"_baked_packed"``), on an
accelerator the baked program on the host CPU (``"_baked_host_cpu"``), and batch 4096 both ways
(``--hlo-dir``: the baked batch-1 program's text, to see each kernel). Weights come
from the shipped checkpoint when it exists (latency does not depend on them), else from a fresh
initialisation. Prints a table and writes
``results/bench_predict_<backend>[_<tag>].json``.

On a CPU, batch-1 latency depends on where XLA's threads run: a control loop pins its process to one core
(``taskset -c 0 python experiments/bench_predict.py --tag pinned``), which removes the cross-core hand-offs
of the default thread pool.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import re
import subprocess
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from dtrt_jax import config as C
from dtrt_jax.data import windows
from dtrt_jax.fileio import enable_compilation_cache, write_text
from dtrt_jax.models import registry
from dtrt_jax.training import predictor, train


@dataclasses.dataclass(frozen=True)
class Config(C.Checked):
    """Prediction latency and training throughput of the trajectory models on the default JAX backend."""

    models: tuple[str, ...] = ("dtrt",)
    """models to benchmark (`dtrt_jax.models.registry` names)"""
    tag: str = ""
    """suffix of the JSON name, e.g. "pinned" for a run under `taskset -c 0` (see the module docstring)"""
    checkpoint_dir: Path = Path("checkpoints")
    """folder of the shipped checkpoints <model>_traj100k (a fresh initialisation where one is missing)"""
    results: Path = Path("results")
    """folder of the JSON"""
    calls: int = 2000
    """timed calls per latency measurement"""
    hlo_dir: Path | None = None
    """write each model's compiled batch-1 most-likely program (weights baked in) here"""
    train_steps: int = 200
    """timed training steps per model (whole calls of 50 steps, at least one)"""
    latency_only: bool = False
    """batch-1 most likely only (plain, baked, queued, compiled ops): no sampling, batch 4096 or training"""
    anchor_python: str | None = None
    """interpreter with torch to time RT's released code in the same run (None: no comparison)"""
    anchor_script: Path = Path("../shared/anchors/rt_bench_torch.py")
    """the anchor timing script (it runs the released code beside it unmodified)"""

    def check(self) -> None:
        for m in self.models:
            if m not in registry.MODELS:
                C.refuse(self, "models", f"unknown model {m!r}; known: {list(registry.MODELS)}")
        if self.anchor_python is not None and not self.anchor_script.is_file():
            C.refuse(self, "anchor_script", f"{self.anchor_script} does not exist")
        C.require(self, ">=1", "calls", "train_steps")


def run_anchor(python: str, script: Path, device: str) -> dict:
    """Time RT's released PyTorch code with ``script`` under ``python`` (a subprocess: torch stays out of
    this process) on ``device`` ("cpu" or "cuda"); returns its JSON report."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "anchor.json"
        env = {**os.environ, "RT_DEVICE": device}
        subprocess.run([python, str(script.resolve()), str(out)], check=True, env=env)
        return json.loads(out.read_text())


def rt_vs_official(port: dict, official: dict) -> dict:
    """Port/official ratios from one ``bench_model("rt")`` report and one anchor report (> 1: port better):
    training samples/s at batch 256, batch-1 most-likely latency (official/port), batch-4096 throughput."""
    return {
        "train_samples_per_s": port["train_b256"]["samples_per_s"]
        / official["train_b256"]["samples_per_s_median"],
        "ml_b1_latency": official["ml_b1"]["p50_ms"] / port["most_likely_b1"]["p50_ms"],
        "best_of_20_b1_latency": official["bo20_b1"]["p50_ms"] / port["best_of_20_b1"]["p50_ms"],
        "ml_b4096_throughput": port["most_likely_b4096"]["windows_per_s"]
        / official["ml_b4096"]["pred_per_s"],
    }


@jax.jit
def _add_one(x):
    return x + 1.0


def _latency(fn, calls: int, warmup: int = 20) -> dict:
    for _ in range(warmup):
        jax.block_until_ready(fn())
    t = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        np.asarray(fn())
        t[i] = time.perf_counter() - t0
    return {
        "p50_ms": float(np.percentile(t, 50) * 1e3),
        "p99_ms": float(np.percentile(t, 99) * 1e3),
        "mean_ms": float(t.mean() * 1e3),
    }


def _pipelined(fn, calls: int = 200) -> dict:
    """Mean time per call when ``calls`` calls are queued back to back and only the last is fetched: the
    device's own time per call when it is the bottleneck (vs :func:`_latency`'s round trip per call)."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    for _ in range(calls - 1):
        fn()
    np.asarray(fn())
    return {"mean_ms": (time.perf_counter() - t0) / calls * 1e3}


_COST_KEYS = ("flops", "bytes accessed", "transcendentals")


def _batch_rows(out: dict, key: str, fn, hb) -> jax.stages.Compiled:
    """``out[key]`` (fetched latency and windows/s), ``out[key + "_pipelined"]`` and ``out[key + "_cost"]``
    (XLA's estimate: flops, bytes accessed) of the compiled ``fn`` at the batch ``hb``; returns the compiled
    program."""
    n = hb.past_pos.shape[0]
    lat = _latency(lambda: fn(hb), 50 if jax.default_backend() != "cpu" else 5, warmup=2)
    out[key] = {**lat, "windows_per_s": n / (lat["mean_ms"] / 1e3)}
    out[key + "_pipelined"] = _pipelined(lambda: fn(hb), 20)
    compiled = fn.lower(hb).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    out[key + "_cost"] = {k: float(v) for k, v in (cost or {}).items() if k in _COST_KEYS}
    return compiled


_BOOKKEEPING = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast"}


def entry_ops(compiled_text: str) -> dict:
    """Instructions of a compiled program's ENTRY computation by opcode, bookkeeping (parameters,
    constants, tuples, bitcasts) left out: on a GPU each is about one kernel launch or copy. ``"total"``
    sums them; the other computations (fused bodies) are not counted."""
    start = compiled_text.index("\nENTRY")
    body = compiled_text[start + 1 :].split("\n}", 1)[0].splitlines()[1:]
    ops: dict[str, int] = {}
    for line in body:
        m = re.search(r"=\s*[^=]*?\s([a-z][a-z0-9\-]*)\(", line)
        if m and m.group(1) not in _BOOKKEEPING:
            ops[m.group(1)] = ops.get(m.group(1), 0) + 1
    return {"total": sum(ops.values()), **dict(sorted(ops.items()))}


def pack_history(h: windows.History) -> jax.Array:
    """A History as one (B, T·(9 + E) + 3) array: positions, velocities, accelerations and extra channels per
    step, then the origin (`unpack_history` inverts it)."""
    seq = jnp.concatenate([h.past_pos, h.past_vel, h.past_acc, h.past_extra], -1)
    return jnp.concatenate([seq.reshape(seq.shape[0], -1), h.origin], -1)


def unpack_history(flat: jax.Array, t_obs: int) -> windows.History:
    """`pack_history`'s inverse for T = ``t_obs`` observed steps."""
    b = flat.shape[0]
    seq = flat[:, :-3].reshape(b, t_obs, -1)
    return windows.History(seq[..., 0:3], seq[..., 3:6], seq[..., 6:9], flat[:, -3:], seq[..., 9:])


def _synthetic_stats(n_extra: int = 0) -> windows.FeatureStats:
    one = np.ones(9 + n_extra, np.float32)
    return windows.FeatureStats(
        one * 0, one * 0.1, np.ones(3, np.float32) * 0.05, np.zeros(3, np.float32), np.ones(3, np.float32)
    )


def bench_model(name: str, a: Config) -> dict:
    ck = a.checkpoint_dir / f"{name}_traj100k"
    if (ck / "meta.json").exists():
        fns, params, meta = predictor.load_params(ck)
        source = str(ck)
        stats = windows.stats_from_json(meta["stats"])
        cfg = C.from_dict(registry.config_class(name), meta["model_config"])
        dt = float(meta["dt"])
    else:
        cfg = registry.config_class(name)()
        stats, dt = _synthetic_stats(), 0.1
        fns = registry.build(name, cfg, stats, 8, 12, dt)
        params = fns.init(jax.random.key(0), predictor.dummy_history(8, 0))
        source = "random init"
    rng = np.random.default_rng(0)

    def hist(b):
        z = jnp.asarray(rng.normal(0, 0.01, (b, 8, 3)).astype(np.float32))
        return windows.History(z, z * 10, z, jnp.zeros((b, 3)), jnp.zeros((b, 8, 0)))

    ml = jax.jit(fns.most_likely)
    h1, hb = hist(1), hist(4096)
    out = {"weights": source, "n_params": int(sum(np.size(x) for x in jax.tree.leaves(params)))}
    out["most_likely_b1"] = _latency(lambda: ml(params, h1), a.calls)
    out["most_likely_b1_pipelined"] = _pipelined(lambda: ml(params, h1))
    out["most_likely_b1_ops"] = entry_ops(ml.lower(params, h1).compile().as_text())
    baked = jax.jit(lambda h: fns.most_likely(params, h))  # the weights compiled in as constants
    out["most_likely_b1_baked"] = _latency(lambda: baked(h1), a.calls)
    out["most_likely_b1_baked_pipelined"] = _pipelined(lambda: baked(h1))
    baked_text = baked.lower(h1).compile().as_text()
    out["most_likely_b1_baked_ops"] = entry_ops(baked_text)
    # one packed input instead of the History's five arrays (each argument is a buffer the runtime hands over)
    packed = jax.jit(lambda flat: fns.most_likely(params, unpack_history(flat, h1.past_pos.shape[1])))
    flat1 = pack_history(h1)
    out["most_likely_b1_baked_packed"] = _latency(lambda: packed(flat1), a.calls)
    out["most_likely_b1_baked_packed_pipelined"] = _pipelined(lambda: packed(flat1))
    if jax.default_backend() != "cpu":  # the same program on this machine's host CPU, for a control loop
        cpu = jax.devices("cpu")[0]
        params_cpu, h1_cpu = jax.device_put(params, cpu), jax.device_put(h1, cpu)
        on_cpu = jax.jit(lambda h: fns.most_likely(params_cpu, h))
        out["most_likely_b1_baked_host_cpu"] = _latency(lambda: on_cpu(h1_cpu), a.calls)
    if a.hlo_dir is not None:  # the compiled program, to see what each kernel is
        a.hlo_dir.mkdir(parents=True, exist_ok=True)
        write_text(a.hlo_dir / f"{name}_most_likely_b1_baked_{jax.default_backend()}.hlo.txt", baked_text)
    if a.latency_only:
        return out
    if (ck / "meta.json").exists():
        pred = predictor.Predictor(ck)
        pos = np.cumsum(rng.normal(0, 0.01, (10, 3)), 0).astype(np.float32)
        out["predictor_api_b1"] = _latency(lambda: pred.most_likely(pos), a.calls)
    if fns.sample is not None:
        smp = jax.jit(fns.sample, static_argnums=3)
        key = jax.random.key(0)
        out["best_of_20_b1"] = _latency(lambda: smp(params, h1, key, 20), max(a.calls // 4, 50))
    lat_b = _latency(lambda: ml(params, hb), 50 if jax.default_backend() != "cpu" else 5, warmup=2)
    out["most_likely_b4096"] = {**lat_b, "windows_per_s": 4096 / (lat_b["mean_ms"] / 1e3)}
    compiled_b = _batch_rows(out, "most_likely_b4096_baked", baked, hb)
    if a.hlo_dir is not None:
        write_text(
            a.hlo_dir / f"{name}_most_likely_b4096_baked_{jax.default_backend()}.hlo.txt",
            compiled_b.as_text(),
        )
    if (
        name == "dtrt"
    ):  # the bfloat16 option (`compute_dtype`; its accuracy: experiments/bf16_table1_check.py)
        half = registry.build(name, cfg, stats, 8, 12, dt, compute_dtype="bfloat16")
        baked16 = jax.jit(lambda h: half.most_likely(params, h))
        out["most_likely_b1_baked_bf16_pipelined"] = _pipelined(lambda: baked16(h1))
        _batch_rows(out, "most_likely_b4096_baked_bf16", baked16, hb)

    # Training throughput at batch 256 on synthetic windows of the right shapes.
    tc = C.TrainConfig(batch_size=256, steps_per_call=50)
    tx = train.make_optimizer(tc, 10_000, model=name)  # the model's published optimiser
    state = train.init_state(params, tx)
    call = train.make_train_call(fns, tx, jax.random.key(1))
    B, n = 256, tc.steps_per_call
    z = lambda *s: jnp.asarray(rng.normal(0, 0.01, s).astype(np.float32))  # noqa: E731
    batches = windows.Windows(
        z(n, B, 8, 3),
        z(n, B, 8, 3),
        z(n, B, 8, 3),
        z(n, B, 12, 3),
        z(n, B, 12, 3),
        z(n, B, 3),
        jnp.zeros((n, B, 8, 0)),
    )
    # compile, then one untimed call (one timed call right after compiling read low on a GPU)
    for _ in range(2):
        state, m = call(state, batches)
        jax.block_until_ready(m)
    calls = max(a.train_steps // n, 1)
    t0 = time.perf_counter()
    for _ in range(calls):
        state, m = call(state, batches)
    jax.block_until_ready(m)
    sps = calls * n / (time.perf_counter() - t0)
    out["train_b256"] = {"steps_per_s": sps, "samples_per_s": sps * B}
    return out


def run(a: Config) -> dict:
    """Benchmark every model of ``a.models``, print the table, write the JSON; returns the report."""
    enable_compilation_cache()
    backend = jax.default_backend()
    report = {
        "backend": backend,
        "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind,
        "platform": platform.platform(),
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "jax": jax.__version__,
        "models": {},
    }
    # the floor under every batch-1 number: one trivial compiled call on a (1, 8, 3) array, fetched to the host
    x1 = jnp.zeros((1, 8, 3), jnp.float32)
    report["floor_b1"] = _latency(lambda: _add_one(x1), a.calls)
    a.results.mkdir(parents=True, exist_ok=True)
    path = a.results / f"bench_predict_{backend}{'_' + a.tag if a.tag else ''}.json"
    for name in a.models:
        report["models"][name] = bench_model(name, a)
        write_text(path, json.dumps(report, indent=2))  # after each model: a time limit keeps what is done
    if "rt" in report["models"] and a.anchor_python is not None and not a.latency_only:
        report["load_avg_before_anchor"] = os.getloadavg()
        report["rt_official"] = run_anchor(
            a.anchor_python, a.anchor_script, "cpu" if backend == "cpu" else "cuda"
        )
        report["rt_vs_official"] = rt_vs_official(report["models"]["rt"], report["rt_official"])
    write_text(path, json.dumps(report, indent=2))
    print(
        f"backend {backend}: {report['device']}; a trivial call's floor {report['floor_b1']['p50_ms']:.3f} ms"
    )
    print(
        f"{'model':18s} {'ML b1 p50/p99 ms':>18s} {'API b1 p50/p99':>16s} {'bo20 b1 p50':>12s} "
        f"{'ML b4096 win/s':>15s} {'train st/s':>11s} {'samples/s':>10s}"
    )
    nan = float("nan")
    for name, r in report["models"].items():
        api = r.get("predictor_api_b1")
        api_s = f"{api['p50_ms']:.3f}/{api['p99_ms']:.3f}" if api else "-"
        tr = r.get("train_b256", {})
        print(
            f"{name:18s} {r['most_likely_b1']['p50_ms']:8.3f}/{r['most_likely_b1']['p99_ms']:<8.3f} "
            f"{api_s:>16s} "
            f"{r.get('best_of_20_b1', {}).get('p50_ms', nan):12.3f} "
            f"{r.get('most_likely_b4096', {}).get('windows_per_s', nan):15.0f} "
            f"{tr.get('steps_per_s', nan):11.1f} {tr.get('samples_per_s', nan):10.0f}"
        )
    for name, r in report["models"].items():
        print(
            f"{name:18s} batch-1 ML: baked {r['most_likely_b1_baked']['p50_ms']:.3f} ms, queued "
            f"{r['most_likely_b1_pipelined']['mean_ms']:.3f} ms/call (baked "
            f"{r['most_likely_b1_baked_pipelined']['mean_ms']:.3f}), {r['most_likely_b1_ops']['total']} "
            f"compiled ops (baked {r['most_likely_b1_baked_ops']['total']}); one packed input "
            f"{r['most_likely_b1_baked_packed']['p50_ms']:.3f} ms"
            + (
                f"; on the host CPU {r['most_likely_b1_baked_host_cpu']['p50_ms']:.3f} ms"
                if "most_likely_b1_baked_host_cpu" in r
                else ""
            )
        )
    if "rt_vs_official" in report:
        r, o = report["rt_vs_official"], report["rt_official"]
        print(
            f"rt port / RT's released code (same run, {o['device']}, torch {o['torch']}): training samples/s "
            f"{r['train_samples_per_s']:.2f}x, batch-1 most likely {r['ml_b1_latency']:.1f}x lower latency, "
            f"best-of-20 {r['best_of_20_b1_latency']:.1f}x, batch-4096 throughput {r['ml_b4096_throughput']:.1f}x"
        )
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    run(tyro.cli(Config))
