"""Training loop, checkpoints (exact resume, error cases), the predictor API and the train/evaluate/predict CLI."""

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from dtrt_jax import cli, load_predictor
from dtrt_jax import config as C
from dtrt_jax.data import traj100k
from dtrt_jax.training import checkpoint, evaluate, predictor, train
from tests.test_dtrt_model import TINY

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "dtrt_traj100k"
TC = C.TrainConfig(batch_size=32, epochs=2, steps_per_call=4, eval_every=8, warmup_steps=4, eval_samples=4)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=120, chunk=128))
    path = tmp_path_factory.mktemp("data") / "tiny.npz"
    traj100k.save(path, ts)
    return path, ts, evaluate.dataset_from_file(ts, C.WindowConfig())


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    _, _, ds = data
    out = tmp_path_factory.mktemp("run") / "full"
    result = train.train("dtrt", TINY, TC, ds, out)
    return out, result


def _params(directory):
    _, params, _ = predictor.load_params(directory)
    return params


def _state_leaves(directory, ds):
    fns = train.registry.build("dtrt", TINY, ds.stats, 8, 12, ds.dt)
    meta = checkpoint.read_meta(directory)
    tx = train.make_optimizer(TC, meta["total_steps"])
    example = predictor.dummy_history(8, 0)
    target = train.init_state(jax.jit(fns.init)(jax.random.key(0), example), tx)
    state, _ = checkpoint.restore_state(directory, target)
    return [np.asarray(x) for x in jax.tree.leaves(state)]


def test_training_runs_and_logs(trained):
    out, result = trained
    meta = checkpoint.read_meta(out)
    assert result.steps == meta["total_steps"] == 2 * meta["steps_per_epoch"]
    assert meta["last"]["step"] == result.steps and "best" in meta
    lines = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    kinds = {x["kind"] for x in lines}
    assert kinds == {"train", "eval"}
    losses = [x["loss"] for x in lines if x["kind"] == "train"]
    assert np.mean(losses[-3:]) < np.mean(losses[:3])  # it learns
    # best = the first evaluation with the lowest validation ML ADE in the log, with that evaluation's metrics
    evals = [x for x in lines if x["kind"] == "eval"]
    assert len(evals) >= 2 and evals[-1]["step"] == result.steps
    ade = [x["ml_ade_mm"] for x in evals]
    best = evals[int(np.argmin(ade))]
    assert meta["best"]["step"] == result.best["step"] == best["step"]
    assert meta["best"]["metrics"] == {k: v for k, v in best.items() if k not in ("kind", "step", "split")}
    # only the last state and the best parameters stay; the superseded entries this run wrote are gone
    kept = {p.name for p in out.iterdir() if p.is_dir() and p.name.startswith(("state_", "params_"))}
    assert kept == {meta["last"]["dir"], meta["best"]["dir"]}
    assert (
        meta["last"]["dir"] == f"state_{result.steps:09d}"
        and meta["best"]["dir"] == f"params_{best['step']:09d}"
    )


def test_resume_is_exact(data, trained, tmp_path):
    _, _, ds = data
    full, result = trained
    out = tmp_path / "interrupted"
    part = train.train("dtrt", TINY, TC, ds, out, stop_after=10)
    assert part.steps < result.steps
    resumed = train.train("dtrt", TINY, TC, ds, out)
    assert resumed.steps == result.steps
    for a, b in zip(_state_leaves(full, ds), _state_leaves(out, ds), strict=True):
        np.testing.assert_array_equal(a, b)


def test_resume_refuses_other_config(data, trained, tmp_path):
    _, _, ds = data
    out = tmp_path / "run"
    shutil.copytree(trained[0], out)
    other = dataclasses.replace(TC, lr=5e-4)
    with pytest.raises(checkpoint.CheckpointError, match=r"different configuration \(train_config: lr"):
        train.train("dtrt", TINY, other, ds, out)


def test_non_finite_loss_stops_without_saving(data, tmp_path):
    _, _, ds = data
    bad = dataclasses.replace(TC, lr=1e30, warmup_steps=0, clip_norm=1e30)
    out = tmp_path / "nan"
    with pytest.raises(train.NonFiniteLossError, match=r"non-finite loss at training step \d+"):
        train.train("dtrt", TINY, bad, ds, out)
    meta = checkpoint.read_meta(out)
    if "best" in meta:
        params = _params(out)
        assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))


def test_checkpoint_errors(trained, tmp_path):
    out = tmp_path / "ck"
    shutil.copytree(trained[0], out)
    with pytest.raises(FileNotFoundError):
        load_predictor(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(checkpoint.CheckpointError, match="no meta.json"):
        load_predictor(empty)
    meta = json.loads((out / "meta.json").read_text())
    # Truncated entry: the parameter files are gone.
    best = out / meta["best"]["dir"]
    for f in best.rglob("*"):
        if f.is_file() and f.stat().st_size > 0 and "ocdbt" not in f.name:
            f.write_bytes(f.read_bytes()[:10])
    with pytest.raises(checkpoint.CheckpointError, match="cannot restore"):
        load_predictor(out)
    shutil.rmtree(best)
    with pytest.raises(checkpoint.CheckpointError, match="missing"):
        load_predictor(out)
    # Incompatible: meta.json describes a different architecture than the stored parameters.
    out2 = tmp_path / "ck2"
    shutil.copytree(trained[0], out2)
    meta2 = json.loads((out2 / "meta.json").read_text())
    meta2["model_config"]["branch"]["d_model"] = 32
    (out2 / "meta.json").write_text(json.dumps(meta2))
    with pytest.raises(checkpoint.CheckpointError, match="cannot restore"):
        load_predictor(out2)
    meta2["version"] = 99
    (out2 / "meta.json").write_text(json.dumps(meta2))
    with pytest.raises(checkpoint.CheckpointError, match="version 99"):
        load_predictor(out2)
    (out2 / "meta.json").write_text("{not json")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        load_predictor(out2)


def test_predictor_matches_windows(data, trained):
    """Raw absolute positions through the predictor == the model on the data pipeline's windows."""
    _, ts, ds = data
    pred = load_predictor(trained[0], rate_hz=10)
    fns, params, _ = predictor.load_params(trained[0])
    i = int(ds.test_traj[0])
    p10 = ts.positions(i)[::2]
    T = 20
    hist = p10[:8]  # first window of that trajectory: positions 0..7, rest at rest before it
    ml = pred.most_likely(hist)
    w = jax.tree.map(lambda x: x[:1], ds.test)
    expect = np.asarray(jax.jit(fns.most_likely)(params, w.history()))[0] + np.asarray(w.origin[0])
    np.testing.assert_allclose(ml, expect, atol=1e-5)
    # With the two extra samples before the window, the second window matches too.
    k = 1 if len(p10) >= 2 * T else None
    if k is not None:
        ml2 = pred.most_likely(p10[T - 2 : T + 8])
        w2 = jax.tree.map(lambda x: x[1:2], ds.test)
        expect2 = np.asarray(jax.jit(fns.most_likely)(params, w2.history()))[0] + np.asarray(w2.origin[0])
        np.testing.assert_allclose(ml2, expect2, atol=1e-5)
    batch = pred.most_likely(np.stack([hist, hist + 0.1]))
    assert batch.shape == (2, 12, 3)
    np.testing.assert_allclose(batch[1] - batch[0], 0.1, atol=1e-5)  # translation equivariant
    s = pred.sample(hist, jax.random.key(0), 7)
    assert s.shape == (7, 12, 3)
    direct = jax.jit(fns.sample, static_argnums=3)(params, w.history(), jax.random.key(0), 7)
    np.testing.assert_allclose(s, np.asarray(direct)[0] + np.asarray(w.origin[0]), atol=1e-5)
    assert pred.sample(np.stack([hist, hist]), jax.random.key(0), 3).shape == (2, 3, 12, 3)


def test_predictor_input_errors(trained):
    pred = load_predictor(trained[0])
    with pytest.raises(ValueError, match="too short"):
        pred.most_likely(np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"shape \(T, 3\)"):
        pred.most_likely(np.zeros((8, 2)))
    bad = np.zeros((8, 3))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pred.most_likely(bad)
    with pytest.raises(ValueError, match="trained on 10 Hz data, not 20 Hz"):
        load_predictor(trained[0], rate_hz=20)


def test_cli_train_evaluate_predict(data, trained, tmp_path, capsys):
    path, ts, _ = data
    js = tmp_path / "eval.json"
    cli.main(["evaluate", "--checkpoint", str(trained[0]), "--data", str(path), "--json", str(js)])
    r = json.loads(js.read_text())
    assert set(r) >= {"most_likely", "best_of_20", "n_windows"}
    for k in ("most_likely", "best_of_20"):
        assert set(r[k]) == {"ade_mm", "fde_mm"} and np.isfinite(r[k]["ade_mm"])
    assert r["best_of_20"]["ade_mm"] <= r["most_likely"]["ade_mm"] * 1.5
    hist = tmp_path / "h.csv"
    np.savetxt(hist, ts.positions(0)[:20:2], delimiter=",", header="x,y,z", comments="")
    out, png = tmp_path / "p.npz", tmp_path / "p.png"
    cli.main(
        [
            "predict",
            "--checkpoint",
            str(trained[0]),
            "--history",
            str(hist),
            "--out",
            str(out),
            "--plot",
            str(png),
        ]
    )
    with np.load(out) as z:
        assert z["most_likely"].shape == (12, 3) and z["samples"].shape == (20, 12, 3)
    assert png.stat().st_size > 5000
    # A rate mismatch between data and model is refused.
    fast = dataclasses.replace(ts, frequency=40)
    traj100k.save(tmp_path / "fast.npz", fast)
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "--checkpoint", str(trained[0]), "--data", str(tmp_path / "fast.npz")])
    assert "runs at 10 Hz" in capsys.readouterr().out
    cli.main(
        [
            "train",
            "--data",
            str(path),
            "--out",
            str(tmp_path / "cli_run"),
            "--train.epochs",
            "1",
            "--train.batch-size",
            "64",
            "--train.eval-every",
            "4",
            "--train.eval-samples",
            "2",
            "--dtrt.branch.d-model",
            "16",
            "--dtrt.branch.d-pos",
            "4",
            "--dtrt.branch.n-past-layers",
            "1",
            "--dtrt.branch.n-decoder-layers",
            "1",
            "--dtrt.branch.d-ff",
            "16",
        ]
    )
    assert checkpoint.read_meta(tmp_path / "cli_run")["model_config"]["branch"]["d_model"] == 16


def test_checkpoint_written_on_another_platform_restores(tmp_path):
    """A checkpoint saved on one platform loads on another: orbax stores each leaf's sharding ("cpu:0" for the
    shipped, CPU-trained checkpoint); restoring without naming the current placement failed with "topology
    mismatch" on an H100. Rewriting the stored device to "cuda:0" reproduces that situation on the CPU."""
    out = tmp_path / "ck"
    shutil.copytree(SHIPPED, out)
    meta = json.loads((out / "meta.json").read_text())
    stored = out / meta["best"]["dir"] / "_sharding"
    text = stored.read_text()
    assert "cpu:0" in text
    stored.write_text(text.replace("cpu:0", "cuda:0"))
    _, want, _ = predictor.load_params(SHIPPED)
    _, got, _ = predictor.load_params(out)
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_cli_train_refuses_more_devices_than_exist(data, tmp_path, capsys):
    path, _, _ = data
    with pytest.raises(SystemExit):
        cli.main(
            [
                "train",
                "--data",
                str(path),
                "--out",
                str(tmp_path / "r"),
                "--devices",
                str(len(jax.devices()) + 1),
            ]
        )
    assert "asked for a mesh of" in capsys.readouterr().out
    assert not (tmp_path / "r").exists()
