"""Best-checkpoint selection and export (training/train.py, training/checkpoint.py).

The validation ADE of each evaluation is scripted (the real metrics with ``ml_ade_mm`` replaced by a chosen
sequence with a tie, a rise and a fall after the minimum), so the selection rule is checked on a sequence
where "best = last", "best = latest tie" and "best forgotten on resume" all give other answers. The
parameters at every evaluation are copied out by a spy on `checkpoint.save_last` (it sees every evaluated
state), which is the independent reference for what `restore_params` and `export_best` must hand back.
Contract checked for the directory: the superseded entries a run wrote are gone, only the "last" state and
the "best" parameters stay (other files, e.g. a manifest, are not looked at).
"""

import dataclasses
import json

import jax
import numpy as np
import pytest

from dtrt_jax import config as C
from dtrt_jax import load_predictor
from dtrt_jax.data import traj100k
from dtrt_jax.training import checkpoint, evaluate, predictor, train
from tests.test_dtrt_model import TINY

# 120 trajectories -> 216 training sequences -> 6 steps per epoch of 32, compiled calls of 4 + 2 steps (the
# programs of test_training's run, so the compilation cache serves both); evaluations at steps 4, 6, 10, 12
TC = C.TrainConfig(batch_size=32, epochs=2, steps_per_call=4, eval_every=2, warmup_steps=4, eval_samples=4)
STEPS = [4, 6, 10, 12]
SCRIPT = [4.0, 3.0, 3.0, 3.5]
"""validation ADE (mm) of the four evaluations: improvements at steps 4 and 6; the tie at step 10 and the
rise at step 12 are not, so best = step 6, last = step 12"""


@pytest.fixture(scope="module")
def ds():
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=120, chunk=128))
    return evaluate.dataset_from_file(ts, C.WindowConfig())


def _leaves(tree):
    return [np.array(x) for x in jax.tree.leaves(tree)]


class _Spies:
    """Scripted validation ADE, and copies of the parameters at every save_last / the steps of save_best."""

    def __init__(self, monkeypatch, script):
        self.script, self.calls, self.params, self.best_steps = list(script), 0, {}, []
        real_errors, real_last, real_best = (
            evaluate.prediction_errors,
            checkpoint.save_last,
            checkpoint.save_best,
        )

        def errors(*a, **kw):
            m = real_errors(*a, **kw)
            value = self.script[self.calls]
            self.calls += 1
            return {**m, "ml_ade_mm": value}

        def save_last(directory, meta, state):
            self.params[int(state.step)] = _leaves(state.params)  # before the next call donates the state
            return real_last(directory, meta, state)

        def save_best(directory, meta, params, step, metrics):
            self.best_steps.append(int(step))
            return real_best(directory, meta, params, step, metrics)

        monkeypatch.setattr(evaluate, "prediction_errors", errors)
        monkeypatch.setattr(checkpoint, "save_last", save_last)
        monkeypatch.setattr(checkpoint, "save_best", save_best)


@pytest.fixture(scope="module")
def scripted(ds, tmp_path_factory):
    out = tmp_path_factory.mktemp("scripted") / "run"
    mp = pytest.MonkeyPatch()
    try:
        spies = _Spies(mp, SCRIPT)
        result = train.train("dtrt", TINY, TC, ds, out)
    finally:
        mp.undo()
    assert spies.calls == len(SCRIPT), "the run did not evaluate through evaluate.prediction_errors"
    assert sorted(spies.params) == STEPS, "the run did not save through checkpoint.save_last"
    return out, result, spies


def _target(ds):
    fns = train.registry.build("dtrt", TINY, ds.stats, 8, 12, ds.dt)
    return jax.jit(fns.init)(jax.random.key(0), predictor.dummy_history(8, 0))


def _entries_on_disk(directory):
    return {p.name for p in directory.iterdir() if p.is_dir() and p.name.startswith(("state_", "params_"))}


def test_best_is_saved_only_on_strict_improvement(scripted):
    out, result, spies = scripted
    meta = checkpoint.read_meta(out)
    evals = [r for r in checkpoint.read_log(out) if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    assert steps == STEPS and [r["ml_ade_mm"] for r in evals] == SCRIPT
    # independent of the code: the running strict minimum of the script
    improved = [s for i, s in enumerate(steps) if SCRIPT[i] < min(SCRIPT[:i], default=np.inf)]
    assert improved == [4, 6]
    assert spies.best_steps == improved
    assert meta["best"]["step"] == result.best["step"] == 6
    assert meta["best"]["metrics"]["ml_ade_mm"] == 3.0
    assert meta["last"]["step"] == result.steps == 12


def test_only_the_last_state_and_the_best_parameters_are_kept(scripted):
    """Four states and two parameter sets were written; the superseded ones are removed."""
    out, _, spies = scripted
    meta = checkpoint.read_meta(out)
    assert len(spies.params) == 4 and len(spies.best_steps) == 2
    kept = _entries_on_disk(out)
    assert kept == {meta["last"]["dir"], meta["best"]["dir"]} == {"state_000000012", "params_000000006"}
    if "entries" in meta:  # a run's manifest, where it keeps one, names the same two
        assert set(meta["entries"]) == kept


def test_restore_params_returns_the_best_evaluated_parameters(ds, scripted, tmp_path):
    out, _, spies = scripted
    params, meta = checkpoint.restore_params(out, _target(ds))
    assert meta == checkpoint.read_meta(out)
    for got, want in zip(_leaves(params), spies.params[6], strict=True):
        np.testing.assert_array_equal(got, want)
    # ...which are not the last ones (the check would be blind to restoring "last" otherwise)
    assert any(not np.array_equal(a, b) for a, b in zip(spies.params[6], spies.params[12], strict=True))
    fns, params2, _ = predictor.load_params(out)
    for got, want in zip(_leaves(params2), spies.params[6], strict=True):
        np.testing.assert_array_equal(got, want)
    # a run that has not evaluated yet has nothing to restore
    bare = tmp_path / "bare"
    bare.mkdir()
    checkpoint.write_meta(bare, {k: v for k, v in meta.items() if k not in ("best", "last", "entries")})
    with pytest.raises(checkpoint.CheckpointError, match="no evaluated parameters"):
        checkpoint.restore_params(bare, _target(ds))
    with pytest.raises(checkpoint.CheckpointError, match="no evaluated parameters to export"):
        checkpoint.export_best(bare, tmp_path / "nothing")


def test_export_best_copies_the_best_parameters_only(ds, scripted, tmp_path):
    out, _, spies = scripted
    src_meta = checkpoint.read_meta(out)
    dst = checkpoint.export_best(out, tmp_path / "shipped")
    names = {p.name for p in dst.iterdir()}
    assert names == {"meta.json", "log.jsonl", "params_000000006"}  # no optimiser state
    meta = checkpoint.read_meta(dst)
    assert "last" not in meta and meta["best"] == src_meta["best"]
    assert meta["exported_from"] == str(out)
    for k in ("model", "model_config", "window_config", "stats", "rate_hz", "dt"):
        assert meta[k] == src_meta[k]
    assert (dst / "log.jsonl").read_text() == (out / "log.jsonl").read_text()
    _, params, _ = predictor.load_params(dst)
    for got, want in zip(_leaves(params), spies.params[6], strict=True):
        np.testing.assert_array_equal(got, want)
    hist = np.cumsum(np.full((10, 3), 0.01, np.float32), axis=0)
    np.testing.assert_array_equal(
        load_predictor(dst).most_likely(hist), load_predictor(out).most_likely(hist)
    )
    json.loads((dst / "meta.json").read_text())  # plain JSON


def test_time_limit_stops_at_a_call_boundary_and_resumes_keeping_the_best(
    ds, scripted, tmp_path, monkeypatch
):
    """time_limit_s = 0: each call stops after its first compiled call with a checkpoint (steps 4, then 6);
    a later call resumes. The best survives the resume: step 6's 4.0 is worse than step 4's 3.0 and is not
    saved. The finished run's parameters equal the uninterrupted run's (the same steps, resumed)."""
    out = tmp_path / "chunked"
    spies = _Spies(monkeypatch, [3.0, 4.0, 1.0, 1.0])
    r1 = train.train("dtrt", TINY, TC, ds, out, time_limit_s=0.0)
    m1 = checkpoint.read_meta(out)
    assert r1.steps == TC.steps_per_call == m1["last"]["step"] == m1["best"]["step"] == 4
    r2 = train.train("dtrt", TINY, TC, ds, out, time_limit_s=0.0)
    m2 = checkpoint.read_meta(out)
    assert r2.steps == 6 == m2["last"]["step"]  # the rest of the epoch: one call of 2 steps
    assert m2["best"]["step"] == 4 and m2["best"]["metrics"]["ml_ade_mm"] == 3.0
    r3 = train.train("dtrt", TINY, TC, ds, out)
    m3 = checkpoint.read_meta(out)
    assert r3.steps == m3["total_steps"] == 12 and spies.calls == 4
    assert spies.best_steps == [4, 10]
    assert m3["best"]["step"] == 10 and _entries_on_disk(out) == {"state_000000012", "params_000000010"}
    evals = [r["step"] for r in checkpoint.read_log(out) if r["kind"] == "eval"]
    assert evals == STEPS  # every evaluation logged once across the three calls
    _, _, reference = scripted
    for got, want in zip(spies.params[12], reference.params[12], strict=True):
        np.testing.assert_array_equal(got, want)
