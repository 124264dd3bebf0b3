"""DTRT's human branch trained in the loop it runs in: Franceschi et al. 2023's iterative procedure (their
"DAgger"-like data aggregation for the intent estimator): record with the current estimator in the loop, add
the recording to the training set, retrain, repeat.

    result = run_dagger(C.DaggerRecipe(base=Path("data/phrc_teach.npz"), rounds=3))

Round 0's estimator E_0 is ``recipe.init`` (a checkpoint directory with ``robot/`` and ``human/``) or, without
one, both branches trained on the base recording (`training.estimators.train_phrc`). Round r = 1 .. R:

1. record ``recipe.scenes`` avoid episodes with E_{r−1} under DCGT in the loop (`loop_controller`: the
   `controllers.forecast_dcgt` pipeline of both branches, by default the paper's loop — the admittance step
   from the measured arm state, K_v 0) on the training scenes of round r: keys ``fold_in(key(train_seed),
   train_first + (r − 1) · scenes + i)`` (`round_scenes`, new scenes every round);
2. train a new human branch from scratch on the aggregate base + rounds 1..r (avoid episodes, the target of
   ``recipe.train.window``; the same epochs, so more steps as the set grows); the robot branch stays E_0's;
3. evaluate E_r on the held-out scenes (seed ``heldout_seed``, index 0 .. heldout − 1): θ, I_ASST, μ with the
   total robot force f_r and with the game's feedback u_r alone (the paper's f_r, eq. 10), W, success,
   collided (mean ± 95% CI, `closed_loop.aggregate`) and the human branch's forecast ML ADE/FDE on those
   closed-loop episodes' windows (`recording_windows.episode_windows`). E_0 is evaluated the same way.

The held-out guard (`check_scene_ranges` before anything runs, `check_heldout` on every round's actual
training set) refuses a held-out seed among the training scenes or the training recordings' episode seeds,
and any training episode whose scene (obstacles and human, `scene_signature`) is a held-out one.

Resumable per stage: ``out/round_<r>/closed_loop.npz`` (the recording), ``train/`` (the training runs, which
resume themselves), ``model/`` (the round's estimator, renamed into place once complete), ``eval.json``;
each is skipped when present. Files are written to a temporary name and renamed. ``out/recipe.json`` records
the recipe; a rerun with another recipe in the same ``out`` is refused (but for ``rounds``: more rounds
continue a run).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.control.dcgt import DCGTParams
from dtrt_jax.controllers import forecast_dcgt
from dtrt_jax.data import recording_windows, recordings
from dtrt_jax.fileio import write_text
from dtrt_jax.phrc import closed_loop
from dtrt_jax.phrc import record as rec_lib
from dtrt_jax.sim import runner
from dtrt_jax.training import checkpoint, estimators, evaluate, predictor


class SceneRange(NamedTuple):
    """Scenes ``fold_in(key(seed), first + i)``, i = 0 .. n − 1 (`phrc.record.episode_keys`)."""

    seed: int
    first: int
    n: int


class HeldOutError(ValueError):
    """A held-out scene would enter a training set."""


# --------------------------------------------------------------------------------------------------------
# the held-out guard (pure)
# --------------------------------------------------------------------------------------------------------


def round_scenes(recipe: C.DaggerRecipe, r: int) -> SceneRange:
    """The training scenes recorded in round r >= 1."""
    if r < 1:
        raise ValueError(f"rounds are numbered from 1, got {r}")
    return SceneRange(recipe.train_seed, recipe.train_first + (r - 1) * recipe.scenes, recipe.scenes)


def heldout_scenes(recipe: C.DaggerRecipe) -> SceneRange:
    return SceneRange(recipe.heldout_seed, 0, recipe.heldout)


def check_scene_ranges(train: Sequence[SceneRange], heldout: SceneRange) -> None:
    """Refuse (`HeldOutError`) a training range of the held-out seed (any index: the seed is the held-out
    set's alone) — which also covers every shared (seed, index) key."""
    for t in train:
        if t.seed == heldout.seed:
            raise HeldOutError(
                f"training scenes (seed {t.seed}, index {t.first}..{t.first + t.n - 1}) use the held-out seed "
                f"{heldout.seed}"
            )


_SIGNATURE = ("obstacle_pos", "obstacle_top", "obstacle_radius", "obstacle_kind", "human_stiffness")
_SIGNATURE += ("human_damping", "human_reaction_time", "human_reaction_distance", "human_clearance")


def scene_signature(rec: recordings.PHRCRecording, i: int) -> bytes:
    """Episode i's scene as bytes: its obstacles and its human's parameters (float32, exactly as drawn; two
    different keys give the same bytes with negligible probability)."""
    parts = []
    for k in _SIGNATURE:
        if k not in rec.episodes:
            raise ValueError(f"the recording has no per-episode field {k!r}: cannot tell its scenes apart")
        parts.append(np.ascontiguousarray(np.asarray(rec.episodes[k][i], np.float32)).tobytes())
    return b"".join(parts)


def check_heldout(
    train: recordings.PHRCRecording, heldout_seed: int, heldout: recordings.PHRCRecording | None = None
) -> None:
    """Refuse (`HeldOutError`) a training set with an episode of the held-out seed (the recordings' per-
    episode ``seed``) or, given the held-out episodes, with an avoid episode whose `scene_signature` is a
    held-out one."""
    seeds = np.asarray(train.episodes.get("seed", np.zeros(0, np.int64)))
    if "seed" not in train.episodes:
        raise ValueError(
            "the training recording has no per-episode field 'seed': the held-out guard needs it"
        )
    bad = np.flatnonzero(seeds == heldout_seed)
    if bad.size:
        raise HeldOutError(
            f"{bad.size} training episode(s) (first: {int(bad[0])}) were recorded with the held-out seed "
            f"{heldout_seed}"
        )
    if heldout is None:
        return
    held = {scene_signature(heldout, int(i)) for i in recording_windows.case_episodes(heldout, "avoid")}
    for i in recording_windows.case_episodes(train, "avoid"):
        if scene_signature(train, int(i)) in held:
            raise HeldOutError(f"training episode {int(i)} is the scene of a held-out episode")


# --------------------------------------------------------------------------------------------------------
# the estimator in the loop, its held-out evaluation
# --------------------------------------------------------------------------------------------------------


def loop_controller(model: Path, runtime: C.RuntimeConfig, measured_state: bool, dt: float):
    """(controller, params) of both branches in ``model`` (``robot/``, ``human/``) under DCGT with
    ``runtime`` (its lookahead and DCGT) and, with ``measured_state``, the admittance step from the measured
    arm state each tick (`forecast_dcgt.make_pipeline`)."""
    robot_b, p_r = forecast_dcgt.load_branch(model / "robot")
    human_b, p_h = forecast_dcgt.load_branch(model / "human")
    dc = runtime.dcgt
    pipe = forecast_dcgt.make_pipeline(
        forecast_dcgt.Player.of_branch(robot_b, dt, "forward"),
        forecast_dcgt.Player.of_branch(human_b, dt, "forward"),
        dt,
        every=int(round(dc.control_hz / dc.predictor_hz)),
        lookahead=runtime.lookahead,
        solver=dc.solver,
        measured_state=measured_state,
    )
    return forecast_dcgt.controller(pipe), forecast_dcgt.ForecastParams(p_r, p_h, DCGTParams.from_config(dc))


FIELDS = (
    *closed_loop.ASSIST_FIELDS,
    ("w", "W [J]"),
    ("success", "success [%]"),
    ("collided", "collided [%]"),
    ("goal_reached", "goal reached [%]"),
)
"""the per-round held-out metrics, the paper's f_r (u_r) first"""


def evaluate_model(
    model: Path, recipe: C.DaggerRecipe, log: Callable[[str], None] = print
) -> tuple[dict, recordings.PHRCRecording]:
    """E = ``model`` in the loop on the held-out scenes: (report, the episodes as a recording). The report
    holds `FIELDS` (mean ± 95% CI) and the human branch's forecast errors on those episodes' windows."""
    sim = dataclasses.replace(recipe.sim, record_series=True)
    dt = 1.0 / sim.control_hz
    ctrl, params = loop_controller(model, recipe.runtime, recipe.measured_state, dt)
    run = runner.make_runner(sim, ctrl, recipe.backend)
    held = heldout_scenes(recipe)
    keys = rec_lib.episode_keys(held.seed, held.first + held.n)[held.first :]
    per, parts = [], []
    t0 = time.perf_counter()
    for a in range(0, held.n, recipe.batch):
        idx = np.arange(a, min(a + recipe.batch, held.n))
        ep = run.avoid(keys[idx], params)
        per.append(closed_loop.episode_metrics(ep, dt))
        parts.append(rec_lib.to_recording(ep, sim, held.seed, -1.0, json.dumps({"heldout": held._asdict()})))
        log(f"held-out: {idx[-1] + 1}/{held.n} episodes, {time.perf_counter() - t0:.0f} s")
    per_episode = {k: np.concatenate([p[k] for p in per]) for k in per[0]}
    rec = recording_windows.concat(parts) if len(parts) > 1 else parts[0]
    win = recording_windows.episode_windows(
        rec, recording_windows.case_episodes(rec, "avoid"), recipe.train.window
    )
    fns, p_h, _ = predictor.load_params(model / "human")
    errs = evaluate.prediction_errors(evaluate.make_prediction_eval(fns, 20), p_h, win, jax.random.key(0))
    report = {
        "metrics": closed_loop.aggregate(per_episode, FIELDS, closed_loop.PERCENT),
        "forecast": {k: errs[k] for k in ("ml_ade_mm", "ml_fde_mm", "min_ade_mm", "min_fde_mm", "n_windows")},
        "forecast_target": recipe.train.window.target,
        "heldout": held._asdict(),
        "seconds": time.perf_counter() - t0,
    }
    return report, rec


# --------------------------------------------------------------------------------------------------------
# the rounds (files)
# --------------------------------------------------------------------------------------------------------


def _publish_dir(build: Callable[[Path], None], dst: Path) -> Path:
    """Build a directory under a temporary name beside ``dst`` and rename it onto ``dst`` (absent)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    try:
        build(tmp)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst


def recipe_json(recipe: C.DaggerRecipe) -> str:
    """The recipe as stable JSON (paths as text)."""
    return json.dumps(dataclasses.asdict(recipe), sort_keys=True, default=str)


def _check_recipe(recipe: C.DaggerRecipe) -> None:
    path = recipe.out / "recipe.json"
    mine = recipe_json(recipe)
    if path.exists():
        old, new = json.loads(path.read_text()), json.loads(mine)
        old.pop("rounds", None), new.pop("rounds", None)  # more rounds continue a run
        if old != new:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise SystemExit(
                f"{path}: this run was started with another recipe ({', '.join(diff)}); use another out"
            )
    else:
        write_text(path, mine)


def train_round(
    rec: recordings.PHRCRecording, rdir: Path, recipe: C.DaggerRecipe, runs, robot_from: Path | None, log
) -> Path:
    """Train ``runs`` on ``rec`` into ``rdir/train`` and publish ``rdir/model`` (each run's best parameters;
    the robot branch copied from ``robot_from`` when it is not among ``runs``)."""
    model = rdir / "model"
    if model.exists():
        return model
    res = estimators.train_phrc(
        rec, rdir / "train", recipe.train, runs=runs, data_info={"dagger_round": rdir.name},
        progress=lambda n, s, t, r: log(f"{rdir.name} {n}: step {s}/{t}") if s % 200 == 0 or s >= t else None,
    )  # fmt: skip
    for name in runs:
        if not res[name].get("done"):
            raise SystemExit(f"{rdir / 'train' / name}: training did not finish; rerun to resume")

    def build(tmp: Path):
        for name in runs:
            checkpoint.export_best(rdir / "train" / name, tmp / name)
        if "robot" not in runs:
            shutil.copytree(robot_from / "robot", tmp / "robot")

    return _publish_dir(build, model)


def run_dagger(recipe: C.DaggerRecipe, log: Callable[[str], None] = print) -> dict:
    """Run (or resume) the rounds of ``recipe`` (module docstring); returns and writes ``out/summary.json``
    (per round: the training set's size, the seconds of each stage this call, the held-out report)."""
    recipe.validate()
    out = recipe.out
    held = heldout_scenes(recipe)
    check_scene_ranges([round_scenes(recipe, r) for r in range(1, recipe.rounds + 1)], held)
    out.mkdir(parents=True, exist_ok=True)
    _check_recipe(recipe)
    base = recordings.load(recipe.base)
    heldout_rec = heldout_scenes_recording(recipe)
    check_heldout(base, held.seed, heldout_rec)
    sim = dataclasses.replace(recipe.sim, record_series=True)
    dt = 1.0 / sim.control_hz
    summary: dict = {"recipe": json.loads(recipe_json(recipe)), "rounds": []}
    parts = [base]
    model_prev: Path | None = None
    for r in range(recipe.rounds + 1):
        rdir = out / f"round_{r}"
        timing: dict = {}
        if r == 0:
            if recipe.init is not None:
                model = recipe.init
            else:
                t0 = time.perf_counter()
                model = train_round(base, rdir, recipe, ("robot", "human"), None, log)
                timing["train_s"] = time.perf_counter() - t0
        else:
            path = rdir / "closed_loop.npz"
            sc = round_scenes(recipe, r)
            if path.exists():
                rec = recordings.load(path)
            else:
                t0 = time.perf_counter()
                ctrl, params = loop_controller(model_prev, recipe.runtime, recipe.measured_state, dt)
                extra = {"dagger_round": r, "estimator": str(model_prev), "measured_state": recipe.measured_state,
                         "runtime": dataclasses.asdict(recipe.runtime)}  # fmt: skip
                rec = rec_lib.record(
                    sim, 0, sc.n, seed=sc.seed, batch=recipe.batch, trim_s=recipe.trim, controller=ctrl,
                    params=params, backend=recipe.backend, first_index=sc.first, config_extra=extra,
                    progress=lambda k, n, r=r: log(f"round {r}: recorded {k}/{n}"),
                )  # fmt: skip
                recordings.save(path, rec)
                timing["record_s"] = time.perf_counter() - t0
            parts.append(rec)
            train_set = recording_windows.concat(parts)
            check_heldout(train_set, held.seed, heldout_rec)
            t0 = time.perf_counter()
            model = train_round(train_set, rdir, recipe, ("human",), model_prev, log)
            timing["train_s"] = time.perf_counter() - t0
        ev_path = rdir / "eval.json"
        report = json.loads(ev_path.read_text()) if ev_path.exists() else None
        if report is not None and set(report["metrics"]) != {k for k, _ in FIELDS}:
            log(f"{ev_path}: stored under another field set (before `FIELDS`), evaluated again")
            report = None
        if report is None:
            t0 = time.perf_counter()
            report, _ = evaluate_model(model, recipe, log)
            write_text(ev_path, json.dumps(report, indent=2))
            timing["eval_s"] = time.perf_counter() - t0
        n_train = sum(int((np.asarray(p.case) == 1).sum()) for p in parts)
        summary["rounds"].append({"round": r, "model": str(model), "avoid_episodes": n_train, **timing,
                                  "heldout": report})  # fmt: skip
        log(f"round {r}: " + "; ".join(f"{lab} {closed_loop.fmt(report['metrics'][k])}" for k, lab in FIELDS)
            + f"; forecast ML ADE {report['forecast']['ml_ade_mm']:.2f} mm")  # fmt: skip
        model_prev = model
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def heldout_scenes_recording(recipe: C.DaggerRecipe) -> recordings.PHRCRecording:
    """The held-out scenes' per-episode fields (obstacles, human), from 0.02 s episodes under impedance
    control: what `check_heldout` compares training scenes with (a scene depends on its key only)."""
    held = heldout_scenes(recipe)
    sim = dataclasses.replace(recipe.sim, duration=1.0 / recipe.sim.predictor_hz, record_series=True)
    return rec_lib.record(
        sim, 0, held.n, seed=held.seed, first_index=held.first, batch=max(held.n, 1), trim_s=-1.0,
        backend="cpu",
    )  # fmt: skip


__all__ = [
    "FIELDS",
    "HeldOutError",
    "SceneRange",
    "check_heldout",
    "check_scene_ranges",
    "evaluate_model",
    "heldout_scenes",
    "heldout_scenes_recording",
    "loop_controller",
    "round_scenes",
    "run_dagger",
    "scene_signature",
    "train_round",
]
