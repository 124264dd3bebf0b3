"""Data parallelism (`dtrt_jax.parallel`): results on 4 devices equal the one-device results.

XLA fixes the number of CPU devices when JAX starts, so the multi-device computations run in a fresh
process (`tests/parallel_worker.py`) with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``; that
process saves raw arrays and facts about the compiled programs, and the comparisons are made here. The
reference of each comparison is the one-device computation (a mesh of 1, or the plain unsharded
``jit(vmap)``). Equal "up to float reassociation": a gradient summed over 4 partial batches, or a batch of
3 items vectorised differently from one of 10, may differ in the last bits.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtrt_jax import parallel

ROOT = Path(__file__).resolve().parents[1]


def _worker(case: str, out: Path) -> tuple[dict, dict]:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    # the same persistent cache as this process (entries are keyed by the XLA flags, so they never mix)
    env.setdefault("DTRT_JAX_CACHE", str(ROOT / ".jax_cache"))
    proc = subprocess.run(
        [sys.executable, "-m", "tests.parallel_worker", case, str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    if proc.returncode != 0:
        pytest.fail(f"worker {case!r} failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    facts = json.loads((out / f"{case}.json").read_text())
    with np.load(out / f"{case}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return facts, arrays


@pytest.fixture(scope="module")
def step(tmp_path_factory):
    return _worker("step", tmp_path_factory.mktemp("step"))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    return _worker("sweep", tmp_path_factory.mktemp("sweep"))


def _pairs(arrays: dict, a: str, b: str):
    keys = sorted(k[len(a) + 1 :] for k in arrays if k.startswith(a + "/"))
    assert keys, f"no arrays under {a}/"
    for k in keys:
        yield k, arrays[f"{a}/{k}"], arrays[f"{b}/{k}"]


# ------------------------------------------------------------------------------------------------------
# training step (make_train_call) on 1 and 4 devices
# ------------------------------------------------------------------------------------------------------


def test_train_step_same_on_1_and_4_devices(step):
    """Three Adam steps from the same state on the same batches: parameters, losses and gradient norms."""
    _, arrays = step
    for k, a, b in _pairs(arrays, "d1", "d4"):
        np.testing.assert_allclose(b, a, rtol=2e-5, atol=1e-7, err_msg=k)


def test_train_step_splits_the_batch(step):
    """On 4 devices each holds a quarter of every batch (shard shape), the parameters are replicated, the
    compiled step does about a quarter of the flops per device, and its only collective is the gradient
    all-reduce; on 1 device there is none."""
    facts, _ = step
    d1, d4 = facts["d1"], facts["d4"]
    assert d1["shard_shape"] == [3, 32, 8, 3] and d4["shard_shape"] == [3, 8, 8, 3]
    assert d4["batch_spec"] == "P(None, 'data')" and d4["param_spec"] == "P()"
    assert d1["collectives"] == [] and d4["collectives"] == ["all-reduce"]
    assert d4["flops"] < 0.4 * d1["flops"]


def test_random_draws_do_not_depend_on_the_split(step):
    """A model's per-window noise drawn from one key over a batch split 4 ways is bit-identical to the
    unsplit draw (threefry partitionable), so DTRT's sampled loss is the same on any device count."""
    _, arrays = step
    np.testing.assert_array_equal(arrays["noise/d4"], arrays["noise/d1"])


# ------------------------------------------------------------------------------------------------------
# a sharded sweep (shard_map of the vmapped function), padded
# ------------------------------------------------------------------------------------------------------


def test_sharded_sweep_equals_unsharded(sweep):
    """DCGT role allocation with the general (SDA) CARE solver for 10 human forces, split over 4 devices
    (padded to 12, cut back to 10) against plain jit(vmap) on one device."""
    facts, arrays = sweep
    ref_keys = sorted(k for k in arrays if k.startswith("ref"))
    assert ref_keys
    for k in ref_keys:
        ref, got = arrays[k], arrays["got" + k[3:]]
        assert got.shape == ref.shape and got.shape[0] == facts["n"], k
        scale = np.abs(ref).max() + 1e-30
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6 * scale, err_msg=k)


def test_sharded_sweep_has_no_collectives_and_refuses_indivisible_batches(sweep):
    facts, _ = sweep
    assert facts["collectives"] == []
    assert facts["out_sharding"] == "P('data',)"
    msg = facts["indivisible_error"]
    assert msg is not None and "10" in msg and "4 devices" in msg


# ------------------------------------------------------------------------------------------------------
# in-process checks (one device)
# ------------------------------------------------------------------------------------------------------


def test_make_mesh_and_errors():
    n = len(jax.devices())
    mesh = parallel.make_mesh()
    assert mesh.axis_names == (parallel.AXIS,) and mesh.size == n
    assert parallel.make_mesh(1).size == 1
    with pytest.raises(ValueError, match=f"asked for a mesh of {n + 1} devices, but JAX sees {n}"):
        parallel.make_mesh(n + 1)
    with pytest.raises(ValueError, match="empty"):
        parallel.make_mesh([])


def test_indivisible_batch_is_refused(step):
    """A batch of 30 over 4 devices: train()'s check and shard_batch name the sizes and the nearest valid
    batch sizes; over one device everything divides."""
    facts, _ = step
    assert facts["batch_error"].startswith(
        "TrainConfig.batch_size of 30 does not divide evenly over the 4 devices"
    )
    assert "28 or 32" in facts["batch_error"]
    assert "of .past_pos of 30" in facts["shard_error"]
    parallel.check_divisible(7, parallel.make_mesh(1))


def test_pad_batch_repeats_the_last_item():
    tree = {"a": np.arange(5), "b": np.arange(10).reshape(5, 2)}
    padded, n = parallel.pad_batch(tree, 4)
    assert n == 5
    np.testing.assert_array_equal(padded["a"], [0, 1, 2, 3, 4, 4, 4, 4])
    np.testing.assert_array_equal(padded["b"][-1], [8, 9])
    same, n = parallel.pad_batch(tree, 5)
    assert n == 5 and same is tree
    with pytest.raises(ValueError, match="disagree"):
        parallel.pad_batch({"a": np.zeros(3), "b": np.zeros(4)}, 2)


def test_run_padded_on_one_device_equals_vmap(key):
    f = jax.vmap(lambda k, s: s * jax.random.normal(k, (3,)), in_axes=(0, None))
    keys = jax.random.split(key, 5)
    run = parallel.sharded_jit(f, parallel.make_mesh(1), (0, None))
    np.testing.assert_array_equal(np.asarray(parallel.run_padded(run, keys, 2.0)), np.asarray(f(keys, 2.0)))


def test_initialize_distributed_checks_its_arguments(monkeypatch):
    monkeypatch.setenv("DTRT_NUM_PROCESSES", "two")
    with pytest.raises(ValueError, match="DTRT_NUM_PROCESSES='two' is not an integer"):
        parallel.initialize_distributed()
    monkeypatch.setenv("DTRT_NUM_PROCESSES", "2")
    monkeypatch.delenv("DTRT_PROCESS_ID", raising=False)
    with pytest.raises(ValueError, match="set both"):
        parallel.initialize_distributed()
    monkeypatch.setenv("DTRT_PROCESS_ID", "2")
    with pytest.raises(ValueError, match="process_id=2 must lie in 0..1"):
        parallel.initialize_distributed()


# ------------------------------------------------------------------------------------------------------
# slow: the whole training loop, and MJX episodes
# ------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_train_same_on_1_and_4_devices_and_resumes_on_2(tmp_path):
    """train() (epoch batches, steps, validation, checkpoints) of the tiny DTRT branch on 1 and on 4
    devices, and a run stopped on 4 devices and resumed on 2: same losses, validation errors and parameters.

    Left out of the parameter comparison: the attention key biases. Their gradient is zero in exact
    arithmetic (adding q.b_k to every logit of a query leaves the softmax unchanged), so what Adam does to
    them is its normalisation of rounding noise, which differs with the summation order; they have no
    effect on any output (the losses and validation errors compared here include their effect)."""
    facts, arrays = _worker("train", tmp_path)
    assert facts["d1"]["devices"]["n_devices"] == 1 and facts["d4"]["devices"]["n_devices"] == 4
    assert facts["resumed"]["devices"]["n_devices"] == 2
    assert facts["d1"]["steps"] == facts["d4"]["steps"] == facts["resumed"]["steps"]
    for other in ("d4", "resumed"):
        for k, a, b in _pairs(arrays, "d1", other):
            if k.startswith("params") and "['key']['bias']" in k:
                continue
            if k.startswith(("train/", "eval/")):
                # the resumed run's log holds the interruption's extra entries: compare at common steps
                kind = k.split("/")[0]
                sa, sb = arrays[f"d1/{kind}/step"], arrays[f"{other}/{kind}/step"]
                common = np.intersect1d(sa, sb)
                assert len(common) >= 2
                a = a[np.searchsorted(sa, common)]
                b = b[np.searchsorted(sb, common)]
            np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6, err_msg=f"{other}: {k}")


# float32 round-off through 100 physics steps, in physical units. The sharded program is compiled as a
# different XLA module than the unsharded one, and its last-bit differences (positions agree to ~2e-7 m)
# are amplified where the episode crosses a threshold: measured, a step of ~2e-5 rad/s in qd and ~2e-4 N
# in the FT reading at one tick of the free episodes; the unsharded batches of 6 and of 2 agree to ~1e-8.
SIM_ATOL = {"f_h": 2e-3, "f_r": 3e-4, "qd": 3e-4, "xd": 1e-4}


@pytest.mark.slow
def test_sharded_episodes_equal_unsharded(tmp_path):
    """Six closed-loop MJX episodes (0.2 s, impedance control, simulated human, avoid and free scenes)
    split over 4 devices (padded to 8) against the unsharded `sim.runner` batch of six: outcomes,
    scenes and discrete series exactly, float series up to float32 round-off (``SIM_ATOL``)."""
    facts, arrays = _worker("sim", tmp_path)
    assert facts["collectives"] == []
    ref_keys = sorted(k for k in arrays if k.startswith("ref"))
    assert len(ref_keys) > 20
    for k in ref_keys:
        ref, got = arrays[k], arrays["got" + k[3:]]
        assert got.shape == ref.shape and got.shape[0] == 6, k
        if np.issubdtype(ref.dtype, np.floating):
            field = k.rsplit(".", 1)[-1]
            atol = SIM_ATOL.get(field, 1e-6) if k.startswith("ref.series") else 1e-6
            np.testing.assert_allclose(got, ref, rtol=1e-6, atol=atol, err_msg=k)
        else:
            np.testing.assert_array_equal(got, ref, err_msg=k)


@pytest.mark.slow
def test_two_processes_form_one_mesh(step, sweep, tmp_path):
    """Two processes of 2 CPU devices each (jax.distributed through `initialize_distributed`'s environment
    variables, gloo collectives), as two hosts would run: the global 4-device training step and the padded
    DCGT sweep equal the one-process results (the one-device step, the unsharded sweep)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    procs = []
    for pid in range(2):
        env = dict(os.environ)
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
        env.update(
            JAX_PLATFORMS="cpu",
            JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
            DTRT_NUM_PROCESSES="2",
            DTRT_PROCESS_ID=str(pid),
            PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        )
        env.setdefault("DTRT_JAX_CACHE", str(ROOT / ".jax_cache"))
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "tests.parallel_worker", "multiprocess", str(tmp_path)],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    errs = []
    for p in procs:
        try:
            _, err = p.communicate(timeout=900)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
        if p.returncode != 0:
            errs.append(f"process {procs.index(p)} exited {p.returncode}:\n{err[-3000:]}")
    if errs:
        pytest.fail("\n".join(errs))
    facts = json.loads((tmp_path / "multiprocess.json").read_text())
    assert facts["process_count"] == 2 and facts["devices"]["n_devices"] == 4
    assert facts["devices"]["devices_per_process"] == 2
    with np.load(tmp_path / "multiprocess.npz") as z:
        got = {k: z[k] for k in z.files}
    _, step_arrays = step
    _, sweep_arrays = sweep
    n_step = 0
    for k, ref in step_arrays.items():
        if k.startswith("d1/"):
            np.testing.assert_allclose(got["d4" + k[2:]], ref, rtol=2e-5, atol=1e-7, err_msg=k)
            n_step += 1
    assert n_step > 5
    for k, ref in sweep_arrays.items():
        if k.startswith("ref"):
            scale = np.abs(ref).max() + 1e-30
            np.testing.assert_allclose(got["got" + k[3:]], ref, rtol=1e-5, atol=1e-6 * scale, err_msg=k)


@pytest.mark.parametrize("platform", ["cpu", "gpu"])  # lax.map / vmap (the "gpu" form runs on any device)
def test_batch_map_equals_a_python_loop(platform):
    """`parallel.batch_map` with pytree-prefix in_axes (a shared leaf inside a mapped argument, a shared
    argument) against a loop over the items; its gradient flows through both forms."""
    rng = np.random.default_rng(0)
    tree = {"a": rng.normal(size=(4, 3)), "b": rng.normal(size=(3,))}  # a mapped, b shared
    x, scale = rng.normal(size=(4, 2)), 1.5

    def f(t, x, s):
        return jnp.tanh(t["a"] * s).sum() * x + t["b"].sum(), t["a"][:2] @ x

    got = jax.jit(parallel.batch_map(f, in_axes=({"a": 0, "b": None}, 0, None), platform=platform))(
        tree, x, scale
    )
    for i in range(4):
        want = f({"a": tree["a"][i], "b": tree["b"]}, x[i], scale)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g[i], w, rtol=1e-6)
    loss = lambda s: parallel.batch_map(f, ({"a": 0, "b": None}, 0, None), platform)(tree, x, s)[0].sum()  # noqa: E731
    fd = (loss(scale + 1e-3) - loss(scale - 1e-3)) / 2e-3
    np.testing.assert_allclose(jax.grad(loss)(scale), fd, rtol=1e-3)
    with pytest.raises(ValueError, match="no argument is mapped"):
        parallel.batch_map(f, (None, None, None), "cpu")(tree, x, scale)
