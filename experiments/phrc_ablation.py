"""Why does DTRT lose to the baselines in simulation? One DCGT loop, one change per row, the same scenes.

Every row runs the `controllers.forecast_dcgt` pipeline — ring buffer -> the players' forecasts (50 Hz) ->
their references at the tick -> DCGT + the closed-loop admittance step — on the same avoid scenes (scene i
from ``fold_in(key(seed), i)``), in the simulator world ``Config.world`` (`config.sim_preset`), and changes
one thing against the DTRT row (the shipped branches, lookahead 0, K_v 1000 N s/m, the paper's κ(‖f_h‖) with
κ_max 0.999):

- the human's reference: DTRT's human branch | Franceschi's LSTM+FC (its own central stencil) | constant
  velocity (no learning) | two oracles from the simulator's privileged plan (`sim.human.intent`,
  `controllers.forecast_dcgt.oracle_human`): the **x_h oracle** (a perfect eq.-13 estimator), the human's
  hand target x_h(t + τ) itself, fresh every tick — the plan's motion and the spring's offset x_h − x ≈
  f_h / K_h —, and the **intended-motion oracle**, the plan's displacement added to the measured arm,
  x(t_p) + p(t_p + τ) − p(t_p), made at the predictor's rate (50 Hz) and held between like a learned
  branch's forecast, without tremor — perfect knowledge of where the human means to go, none of the
  spring's offset. Each oracle runs with the nominal robot path and with DTRT's robot branch, each in
  both loops (commanded and measured arm state): a 2 × 2 × 2 grid, one change per comparison;
- the robot's reference: DTRT's robot branch (task-anchored: absolute position among its features) | the
  task's nominal path | a robot branch trained on relative features only (``--relative-robot``, when given);
- the lookahead τ at which the forecasts are read (0 / 40 / 80 / 120 ms);
- the role weight: κ(‖f_h‖) | fixed ½ | ≈ 1 (κ fixed 0.999: the robot a pure follower) | uncertainty-aware
  (`control.dcgt.uncertainty_role_weights`, β ½, the branches' spread from 8 samples each);
- velocity tracking K_v: 1000 (DTRT's) | 0 (the paper's law); its fade with κ, (2(1 − κ))^p K_v, p = 1 (DTRT's)
  | 2 | 4 | 8 (kept while the robot leads, gone sooner once the human guides);
- the world: the published human and sensing (default) | the earlier ideal one;
- the admittance's state: the reference model's own commanded point (default) | the measured arm each tick;
- an energy tank on the robot's active force (`control.energy_tank`, `TANK`): none (default) | on, in the
  measured-state loop with K_v 1000 and 0.

Per row (mean ± 95% CI over the scenes): θ, I_ASST, μ (over the guided samples, |f_h| > 1 N, |f_r| > 0.1 N)
computed twice (`phrc.closed_loop.episode_metrics`) — with the game's feedback u_r = −K_r(Y − Y_ref) alone
(the paper's f_r, eq. 10: the headline columns, and what the findings compare with the paper) and with the
total robot force f_r beside —, W, W⁺, success, collided, time to goal, f_r roughness, and f_r's three
parts (game feedback, velocity tracking −(2(1 − κ))^p K_v(ẋ − ẋ_ref), feed-forward M ẍ_ref + D ẋ_ref): their
RMS and their mean component along f_h over the guided samples.

Writes ``results/phrc_ablation.md|json|png``; chunked and resumable (``results/phrc_ablation_chunks``, a
fingerprint of each row's configuration, the checkpoints' contents and the simulator).

    python experiments/phrc_ablation.py --n 256                    # CPU (C MuJoCo physics), every row
    python experiments/phrc_ablation.py --n 1024 --backend mjx     # GPU
    python experiments/phrc_ablation.py --rows dtrt oracle --n 16  # a few rows
    python experiments/phrc_ablation.py --rows oracle oracle_dtrt_robot oracle_measured \
        oracle_dtrt_robot_measured motion_oracle motion_oracle_dtrt_robot motion_oracle_measured \
        motion_oracle_dtrt_robot_measured --n 256                 # the oracle grid
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
from pathlib import Path
from typing import Literal

import jax
import numpy as np
import tyro

from dtrt_jax import config as C
from dtrt_jax import resumable
from dtrt_jax.control.dcgt import DCGTParams
from dtrt_jax.controllers import forecast_dcgt
from dtrt_jax.fileio import enable_compilation_cache, write_text
from dtrt_jax.phrc import chunked, closed_loop, selection
from dtrt_jax.sim import episode, runner

PAPER_DTRT = closed_loop.PAPER["dtrt"]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row: who supplies each player's reference, the lookahead (ticks), the role weight, K_v (N s/m)
    and the world (a `config.sim_preset` name)."""

    name: str
    label: str
    human: Literal["dtrt", "lstm", "cv", "oracle", "intent_motion"] = "dtrt"
    """the human's reference; "oracle" (the x_h oracle) and "intent_motion" (the intended-motion oracle):
    `forecast_dcgt.oracle_human`"""
    robot: Literal["dtrt", "relative", "nominal"] = "dtrt"
    lookahead: int = 0
    kappa: Literal["force", "half", "follower", "uncertainty"] = "force"
    velocity_gain: float = 1000.0
    world: str = "published"
    measured_state: bool = False
    """the admittance step from the measured arm state each tick (`forecast_dcgt.make_pipeline`)"""
    velocity_fade: float = 1.0
    """p of K_v's fade, (2(1 − κ))^p K_v (`config.DCGTConfig.velocity_fade`)"""
    energy_tank: bool = False
    """an energy tank (`TANK`) bounds the energy the robot's active force injects (`control.energy_tank`)"""


XH_ORACLE = forecast_dcgt.HUMAN_ORACLES["oracle"]
MOTION_ORACLE = forecast_dcgt.HUMAN_ORACLES["intent_motion"] + " (plan displacement from the measured arm)"
VARIANTS = (
    Variant("dtrt", "DTRT, K_v fade linear (p = 1: the online estimator before this ablation)"),
    Variant("dtrt_la4", "DTRT, lookahead 40 ms", lookahead=4),
    Variant("dtrt_la8", "DTRT, lookahead 80 ms", lookahead=8),
    Variant("dtrt_la12", "DTRT, lookahead 120 ms", lookahead=12),
    Variant("oracle", f"{XH_ORACLE}, nominal robot path", human="oracle", robot="nominal"),
    Variant("oracle_la4", "x_h oracle, lookahead 40 ms", human="oracle", robot="nominal", lookahead=4),
    Variant("oracle_la8", "x_h oracle, lookahead 80 ms", human="oracle", robot="nominal", lookahead=8),
    Variant("oracle_la12", "x_h oracle, lookahead 120 ms", human="oracle", robot="nominal", lookahead=12),
    Variant(
        "oracle_kv0",
        "x_h oracle, K_v 0 (the paper's law)",
        human="oracle",
        robot="nominal",
        velocity_gain=0.0,
    ),
    Variant("oracle_dtrt_robot", f"{XH_ORACLE}, DTRT robot branch", human="oracle"),
    Variant("dtrt_nominal_robot", "DTRT human branch, nominal robot path", robot="nominal"),
    Variant("relative_robot", "DTRT, robot branch on relative features", robot="relative"),
    Variant("lstm_human", "LSTM+FC human forecast, DTRT robot branch", human="lstm"),
    Variant("cv_human", "constant-velocity human forecast, DTRT robot branch", human="cv"),
    Variant(
        "cv_nominal", "constant-velocity human, nominal robot (no learning)", human="cv", robot="nominal"
    ),
    Variant("kappa_half", "DTRT, κ fixed ½", kappa="half"),
    Variant("kappa_follower", "DTRT, κ ≈ 1 (fixed 0.999: pure follower)", kappa="follower"),
    Variant("kv0", "DTRT, K_v 0 (the paper's law)", velocity_gain=0.0),
    Variant("uncertainty", "DTRT, uncertainty-aware κ (β ½)", kappa="uncertainty"),
    Variant("ideal_world", "DTRT in the ideal world (no tremor, exact sensing)", world="ideal"),
    Variant("oracle_ideal", "x_h oracle in the ideal world", human="oracle", robot="nominal", world="ideal"),
    # the human's two behaviour worlds (`config.human_sensitivity`): an arm that relaxes while it is followed,
    # a plan that lags the robot's by a simple reaction time
    Variant("relaxing", "DTRT, a relaxing human", world="relaxing"),
    Variant("reaction_lag", "DTRT, a human lagging by a reaction time", world="reaction_lag"),
    Variant(
        "oracle_measured_relaxing",
        "x_h oracle, measured arm state, a relaxing human",
        human="oracle",
        robot="nominal",
        measured_state=True,
        world="relaxing",
    ),
    Variant(
        "oracle_measured_reaction_lag",
        "x_h oracle, measured arm state, a human lagging by a reaction time",
        human="oracle",
        robot="nominal",
        measured_state=True,
        world="reaction_lag",
    ),
    Variant("measured", "DTRT, admittance from the measured arm state", measured_state=True),
    Variant("measured_kv0", "DTRT, measured arm state, K_v 0", measured_state=True, velocity_gain=0.0),
    Variant(
        "oracle_measured",
        f"{XH_ORACLE}, nominal robot path, measured arm state",
        human="oracle",
        robot="nominal",
        measured_state=True,
    ),
    Variant(
        "cv_measured",
        "constant-velocity human, DTRT robot, measured arm state",
        human="cv",
        measured_state=True,
    ),
    Variant("fade2", "DTRT, K_v fade (2(1 − κ))²", velocity_fade=2.0),
    Variant("fade4", "DTRT, K_v fade (2(1 − κ))⁴", velocity_fade=4.0),
    Variant("fade8", "DTRT, K_v fade (2(1 − κ))⁸", velocity_fade=8.0),
    Variant(
        "oracle_fade4", "x_h oracle, K_v fade (2(1 − κ))⁴", human="oracle", robot="nominal", velocity_fade=4.0
    ),
    Variant(
        "measured_fade4",
        "DTRT, measured arm state, K_v fade (2(1 − κ))⁴",
        measured_state=True,
        velocity_fade=4.0,
    ),
    # the fair-oracle grid (issue 34): {x_h, intended-motion} × {nominal path, DTRT robot branch} × {commanded,
    # measured arm state}; the x_h oracle's other three cells are the rows oracle, oracle_dtrt_robot and
    # oracle_measured above
    Variant(
        "oracle_dtrt_robot_measured",
        f"{XH_ORACLE}, DTRT robot branch, measured arm state",
        human="oracle",
        measured_state=True,
    ),
    Variant("motion_oracle", f"{MOTION_ORACLE}, nominal robot path", human="intent_motion", robot="nominal"),
    Variant("motion_oracle_dtrt_robot", f"{MOTION_ORACLE}, DTRT robot branch", human="intent_motion"),
    Variant(
        "motion_oracle_measured",
        f"{MOTION_ORACLE}, nominal robot path, measured arm state",
        human="intent_motion",
        robot="nominal",
        measured_state=True,
    ),
    Variant(
        "motion_oracle_dtrt_robot_measured",
        f"{MOTION_ORACLE}, DTRT robot branch, measured arm state",
        human="intent_motion",
        measured_state=True,
    ),
    # the upper bound in the paper's own loop (measured arm state, K_v 0): both oracles with DTRT's robot branch
    Variant(
        "oracle_dtrt_robot_measured_kv0",
        f"{XH_ORACLE}, DTRT robot branch, measured arm state, K_v 0",
        human="oracle",
        measured_state=True,
        velocity_gain=0.0,
    ),
    Variant(
        "oracle_measured_kv0",
        f"{XH_ORACLE}, nominal robot path, measured arm state, K_v 0",
        human="oracle",
        robot="nominal",
        measured_state=True,
        velocity_gain=0.0,
    ),
    Variant(
        "motion_oracle_dtrt_robot_measured_kv0",
        f"{MOTION_ORACLE}, DTRT robot branch, measured arm state, K_v 0",
        human="intent_motion",
        measured_state=True,
        velocity_gain=0.0,
    ),
    Variant("measured_tank", "DTRT, measured arm state, energy tank", measured_state=True, energy_tank=True),
    Variant(
        "measured_kv0_tank",
        "DTRT, measured arm state, K_v 0, energy tank",
        measured_state=True,
        velocity_gain=0.0,
        energy_tank=True,
    ),
)
SENSITIVITY = tuple(
    Variant(
        f"sens_{w.name}",
        f"{XH_ORACLE}, DTRT robot branch, measured arm state; {w.name} ({w.field} {w.side})",
        human="oracle",
        measured_state=True,
        world=w.name,
    )
    for w in C.human_sensitivity()
)
"""the upper-bound loop (`oracle_dtrt_robot_measured`) in every sensitivity world of the simulated human
(`config.human_sensitivity`: each assumption of `HumanConfig` at its low or high value, the relaxing and
reaction-lag worlds); not in the default rows (``--rows sens_...``)"""
BY_NAME = {v.name: v for v in VARIANTS + SENSITIVITY}
DEFAULT_ROWS = (
    "oracle", "oracle_dtrt_robot", "oracle_measured", "oracle_dtrt_robot_measured", "oracle_dtrt_robot_measured_kv0",
    "oracle_measured_kv0", "motion_oracle", "motion_oracle_dtrt_robot", "motion_oracle_measured", "motion_oracle_dtrt_robot_measured",
    "motion_oracle_dtrt_robot_measured_kv0", "measured_kv0", "fade4", "dtrt", "measured", "measured_fade4",
    "relaxing", "reaction_lag", "oracle_measured_relaxing", "oracle_measured_reaction_lag", "measured_tank",
    "measured_kv0_tank",
)  # fmt: skip
"""the rows reported in ``results/phrc_ablation.md`` (under the cited human): the fair-oracle grid and its
paper-loop cells, the learned loops the selection compares, the human's behaviour worlds, the tank; the other
`VARIANTS` (lookahead, κ, the robot's reference, the world, K_v fades) run with ``--rows``"""
TANK = C.EnergyTankConfig()
"""the tank rows' constants (`config.EnergyTankConfig`'s defaults: assumptions from the task's energy scale,
fixed before any tank row ran)"""
UNCERTAINTY_BETA = 0.5
"""β of the uncertainty-aware row: the robot's authority scales with σ_h/σ_r (a choice, not tuned)"""
SPREAD_SAMPLES = 8
ORACLE_HORIZON = 12


@dataclasses.dataclass(frozen=True)
class Config(chunked.ChunkedConfig):
    rows: tuple[str, ...] = DEFAULT_ROWS
    n: int = 256
    """avoid scenes per row"""
    chunk: int = 64
    """scenes per compiled call / chunk file"""
    seed: int = 5000
    """scene seed (no tuning or selection used it)"""
    duration: float = 10.0
    dtrt_dir: Path = Path("checkpoints/dtrt_phrc")
    lstm_dir: Path = Path("checkpoints/franceschi_phrc")
    relative_robot: Path | None = None
    """a robot branch trained on relative features (``dtrt phrc train --runs robot
    --dtrt.branch.no-absolute-position``): the ``relative_robot`` row, skipped without it"""
    aggregate_only: bool = False

    def check(self) -> None:
        super().check()
        bad = [r for r in self.rows if r not in BY_NAME]
        if bad:
            C.refuse(self, "rows", f"unknown {bad}; known: {list(BY_NAME)}")


# --------------------------------------------------------------------------------------------------------
# building a row
# --------------------------------------------------------------------------------------------------------


def dcgt_config(v: Variant) -> C.DCGTConfig:
    base = dataclasses.replace(
        C.RuntimeConfig().dcgt, velocity_gain=v.velocity_gain, velocity_fade=v.velocity_fade
    )
    if v.kappa == "half":
        return dataclasses.replace(base, kappa_fixed=0.5)
    if v.kappa == "follower":
        return dataclasses.replace(base, kappa_fixed=0.999)
    if v.kappa == "uncertainty":
        return dataclasses.replace(base, uncertainty_gain=UNCERTAINTY_BETA)
    return base


def build(v: Variant, cfg: Config, dt: float):
    """(controller, params, episode options, the checkpoints it reads) of row ``v``."""
    spread = SPREAD_SAMPLES if v.kappa == "uncertainty" else 0
    files = []
    robot_b = human_b = None
    if v.robot in ("dtrt", "relative"):
        d = cfg.dtrt_dir / "robot" if v.robot == "dtrt" else cfg.relative_robot
        if d is None:
            raise FileNotFoundError("the relative_robot row needs --relative-robot")
        robot_b, p_r = forecast_dcgt.load_branch(d)
        robot = forecast_dcgt.Player.of_branch(robot_b, dt, "forward", spread)
        files.append(d)
    else:
        robot, p_r = forecast_dcgt.NOMINAL, ()
    if v.human == "dtrt":
        human_b, p_h = forecast_dcgt.load_branch(cfg.dtrt_dir / "human")
        human = forecast_dcgt.Player.of_branch(human_b, dt, "forward", spread)
        files.append(cfg.dtrt_dir / "human")
    elif v.human == "lstm":
        human_b, p_h = forecast_dcgt.load_branch(cfg.lstm_dir)
        human = forecast_dcgt.Player.of_branch(human_b, dt, "central")
        files.append(cfg.lstm_dir)
    elif v.human == "cv":
        hist = robot.history if robot.forecast is not None else 10
        horizon = robot.horizon if robot.forecast is not None else 12
        human, p_h = forecast_dcgt.constant_velocity_player(hist, horizon), ()
    else:
        human, p_h = forecast_dcgt.oracle_human(v.human, robot, ORACLE_HORIZON)[0], ()
    dc = dcgt_config(v)
    every = int(round(dc.control_hz / dc.predictor_hz))
    pipe = forecast_dcgt.make_pipeline(
        robot,
        human,
        dt,
        every=every,
        lookahead=v.lookahead,
        solver=dc.solver,
        uncertainty=v.kappa == "uncertainty",
        measured_state=v.measured_state,
        tank=TANK if v.energy_tank else None,
    )
    oracle = v.human in forecast_dcgt.HUMAN_ORACLES
    options = episode.EpisodeOptions(
        oracle_horizon=forecast_dcgt.oracle_human(v.human, robot, ORACLE_HORIZON)[1] if oracle else 0
    )
    params = forecast_dcgt.ForecastParams(p_r, p_h, DCGTParams.from_config(dc))
    return forecast_dcgt.controller(pipe), params, options, files


# --------------------------------------------------------------------------------------------------------
# per-episode metrics
# --------------------------------------------------------------------------------------------------------


def part_metrics(ep, dt: float, mcfg: C.PHRCMetricConfig = C.PHRCMetricConfig()) -> dict:
    """f_r's parts per episode (B,): RMS over the episode and mean component along f_h over the guided
    samples with |f_h| > f_h_min, of the game's feedback u_r (``series.f_r_paper``), the K_v term and the
    feed-forward (``series.aux``, `forecast_dcgt.ForecastAux`) and the total f_r. (θ, I_ASST, μ on u_r and
    on the total are `closed_loop.episode_metrics`'.)"""
    s = ep.series
    aux = s.aux
    f_h = np.asarray(s.f_h, np.float64)
    guided = np.asarray(s.guiding)
    out = {}
    nh = np.linalg.norm(f_h, axis=-1)
    sel = guided & (nh > mcfg.f_h_min)
    unit = f_h / np.maximum(nh, 1e-9)[..., None]
    parts = (("fb", s.f_r_paper), ("kv", aux.f_r_velocity), ("ff", aux.f_r_feedforward), ("fr", s.f_r))
    for name, part in parts:
        part = np.asarray(part, np.float64)
        out[f"rms_{name}"] = np.sqrt(np.mean(np.sum(part * part, -1), -1))
        along = np.sum(part * unit, -1)
        cnt = sel.sum(-1)
        out[f"along_{name}"] = np.where(
            cnt > 0, np.sum(np.where(sel, along, 0.0), -1) / np.maximum(cnt, 1), np.nan
        )
    return out


FIELDS = (
    *closed_loop.ASSIST_FIELDS,
    ("w", "W [J]"),
    ("w_pos", "W⁺ [J]"),
    ("success", "success [%]"),
    ("collided", "collided [%]"),
    ("time_to_goal", "time to goal [s]"),
    ("fr_rough", "f_r(total) roughness [N]"),
)
PART_FIELDS = (
    ("rms_fr", "RMS f_r"),
    ("rms_fb", "RMS u_r (game)"),
    ("rms_kv", "RMS K_v term"),
    ("rms_ff", "RMS feed-forward"),
    ("along_fr", "f_r along f_h"),
    ("along_fb", "u_r along f_h"),
    ("along_kv", "K_v term along f_h"),
    ("along_ff", "feed-forward along f_h"),
)
PERCENT = {"success", "collided"}


# --------------------------------------------------------------------------------------------------------
# running and reporting
# --------------------------------------------------------------------------------------------------------


CHUNKS = "phrc_ablation_chunks"


def run_row(v: Variant, cfg: Config, deadline: resumable.Deadline, log=print) -> list[Path]:
    sim_cfg = C.sim_preset(v.world, C.SimConfig(duration=cfg.duration, record_series=True))
    dt = 1.0 / sim_cfg.control_hz
    ctrl, params, options, files = build(v, cfg, dt)
    fp = row_fingerprint(v, cfg, sim_cfg, files)
    keys = closed_loop.scene_keys(cfg.seed, cfg.n)
    run = None

    def compute(start, idx):
        nonlocal run
        if run is None:
            run = runner.make_runner(sim_cfg, ctrl, runner.resolve_backend(cfg.backend), options=options)
        ep = run.avoid(keys[idx], params)
        return {**closed_loop.episode_metrics(ep, dt), **part_metrics(ep, dt)}

    return chunked.run_chunked(cfg, CHUNKS, v.name, fp, compute, deadline, lambda m: log(f"{v.name}: {m}"))


def row_fingerprint(v: Variant, cfg: Config, sim_cfg: C.SimConfig, files: list) -> str:
    """The fingerprint of row ``v``'s chunks: the row's settings (its label aside), the DCGT it builds, the
    row kinds' constants, the simulator, n, chunk, the checkpoints' contents and the per-episode metrics'
    version (`closed_loop.METRICS_VERSION`: chunks of θ, I_ASST, μ on the total force alone, the committed
    ones before it, are refused)."""
    kinds = {"beta": UNCERTAINTY_BETA, "spread_samples": SPREAD_SAMPLES, "oracle_horizon": ORACLE_HORIZON}
    if v.energy_tank:
        kinds["tank"] = dataclasses.asdict(TANK)
    rest = {"sim": sim_cfg, "n": cfg.n, "chunk": cfg.chunk, "metrics": closed_loop.METRICS_VERSION}
    variant, dcgt = dataclasses.asdict(v), dataclasses.asdict(dcgt_config(v))
    return resumable.fingerprint({"spec": {"variant": variant, "dcgt": dcgt, **kinds}, **rest}, files)


def aggregate(per: dict) -> dict:
    return closed_loop.aggregate(per, FIELDS + PART_FIELDS, PERCENT)


SELECTION = {"success_min": selection.SUCCESS_MIN, "collided_max": selection.COLLIDED_MAX}
"""The bar of the rule that picks the shipped loop (`phrc.selection`, docs/selection-rule.md, declared in its
own commit before the rows it selects from ran): among the learned DTRT rows (both branches DTRT's, κ from
the force, the published world), success ≥ 99% and collided ≤ 0.5%, then the highest μ on the paper's f_r
(ties by overlapping intervals: the lowest θ(u_r), then W); none: the paper-faithful loop (measured arm
state, K_v 0). Evaluated on this script's seed; the pick is then reported on scenes of another seed."""


def learned_rows(rows: list[dict]) -> list[dict]:
    """The candidates of the selection: both branches DTRT's, κ from the force, the published world."""
    return [
        r for r in rows
        if r["variant"]["human"] == "dtrt" and r["variant"]["robot"] == "dtrt" and r["variant"]["kappa"] == "force"
        and r["variant"]["world"] == "published"
    ]  # fmt: skip


def select_row(rows: list[dict]) -> tuple[dict | None, selection.Selection | None]:
    """The row `phrc.selection.select` picks among `learned_rows` and its reasons; (None, None) while the
    paper-faithful row (the fallback) has not run."""
    cands = learned_rows(rows)
    if selection.PAPER_FAITHFUL not in {r["name"] for r in cands}:
        return None, None
    sel = selection.select([selection.Candidate(r["name"], False, r["aggregate"]) for r in cands])
    return next(r for r in cands if r["name"] == sel.chosen), sel


def findings(rows: list[dict]) -> list[str]:
    """The diagnosis, generated from the rows it cites: each finding's claim is stated only where its rule
    (beside it, on the rows' means) holds, else the line says the rows no longer show it; lines are left out
    where a row is missing. Every rule and every comparison with the paper is on the paper's f_r (u_r: the
    headline keys); the total force's numbers are cited beside, never compared with the paper alone."""
    by = {r["name"]: r["aggregate"] for r in rows}
    T = closed_loop.TOTAL

    def v(name: str, key: str) -> float:
        return by[name][key]["mean"]

    def m(name: str, key: str) -> str:
        return f"{v(name, key):.1f}"

    def has(*names: str) -> bool:
        return all(n in by for n in names)

    def core(name: str) -> str:
        return (f"θ(u_r) {m(name, 'theta_deg')}°, I_ASST(u_r) {m(name, 'i_asst')} N, μ(u_r) {m(name, 'mu_pct')}%, "
                f"W {m(name, 'w')} J, success {m(name, 'success')}%")  # fmt: skip

    def total(name: str) -> str:
        return (f"θ(total) {m(name, 'theta_deg' + T)}°, I_ASST(total) {m(name, 'i_asst' + T)} N, "
                f"μ(total) {m(name, 'mu_pct' + T)}%")  # fmt: skip

    def unassisted(name: str) -> bool:  # neither θ(u_r) < 90° nor μ(u_r) > 50%
        return v(name, "theta_deg") >= 90 and v(name, "mu_pct") <= 50

    def short_of_paper(name: str, suffix: str = "") -> list[str]:  # the paper's DTRT metrics not beaten
        p = PAPER_DTRT
        beaten = {
            f"θ {p['theta_deg']}°": v(name, "theta_deg" + suffix) < p["theta_deg"],
            f"I_ASST {p['i_asst']} N": v(name, "i_asst" + suffix) > p["i_asst"],
            f"μ {p['mu_pct']}%": v(name, "mu_pct" + suffix) > p["mu_pct"],
            f"W {p['w']} J": v(name, "w") < p["w"],
        }
        return [k for k, ok in beaten.items() if not ok]

    def versus_paper(name: str) -> str:
        short = short_of_paper(name)
        if not short:
            return "past the paper's DTRT on every metric (θ, I_ASST, μ on u_r, and W)"
        text = "short of the paper's DTRT (" + ", ".join(short) + ") on u_r"
        if not short_of_paper(name, T):
            text += "; only the total force would put it past the paper on every metric"
        return text

    def finding(holds: bool, claim: str, text: str, rule: str) -> str:
        return (
            f"- **{claim}**{text}" if holds else f"- **Not shown by these rows: {claim}** (its rule: {rule})"
        )

    L = ["## What the rows show", "", f"On two definitions of f_r: {closed_loop.BASIS}", ""]
    if has("oracle", "oracle_measured"):
        L.append(
            finding(
                unassisted("oracle") and v("oracle_measured", "theta_deg") < v("oracle", "theta_deg")
                and v("oracle_measured", "mu_pct") > v("oracle", "mu_pct"),
                "With perfect intent, the admittance's state limits the default loop.",
                f" With perfect intent (the x_h oracle, nominal robot path) and the admittance integrated on its "
                f"own commanded state (the default): {core('oracle')} — not θ(u_r) < 90° nor μ(u_r) > 50%. The same oracle with the "
                f"admittance stepped from the measured arm each tick: {core('oracle_measured')}, "
                f"{versus_paper('oracle_measured')}. Total force: {total('oracle')}; measured state "
                f"{total('oracle_measured')}.",
                "the oracle row has θ(u_r) ≥ 90° and μ(u_r) ≤ 50%; the measured-state oracle a lower θ(u_r) and a "
                "higher μ(u_r)",
            )
        )  # fmt: skip
    if has("dtrt", "measured", "cv_measured"):
        L.append(
            finding(
                max(v("measured", "success"), v("cv_measured", "success")) < SELECTION["success_min"],
                "With learned forecasts the measured-state loop fails",
                f": DTRT {core('measured')}, collided {m('measured', 'collided')}%; constant velocity "
                f"{core('cv_measured')}. Only the oracle's forecast is accurate enough for that loop (not tested: "
                f"why; the forecasts are re-anchored at the measured arm every 20 ms, so their errors reach the arm "
                f"directly).",
                f"both measured-state rows succeed in under {SELECTION['success_min']:g}% of the scenes",
            )
        )
    if has("dtrt"):
        a = by["dtrt"]
        L.append(finding(
            a["rms_ff"]["mean"] > max(a["rms_fb"]["mean"], a["rms_kv"]["mean"]) and a["theta_deg"]["mean"] > 90
            and a["along_kv"]["mean"] < 0,
            "The total f_r is mostly feed-forward",
            f" (docs/design.md §6's M ẍ_ref + D ẋ_ref, along the path): RMS {a['rms_ff']['mean']:.1f} N against "
            f"the game's feedback u_r {a['rms_fb']['mean']:.1f} N and K_v's {a['rms_kv']['mean']:.1f} N (DTRT "
            f"row); u_r itself, the paper's f_r, opposes the human (θ(u_r) {a['theta_deg']['mean']:.0f}°), K_v "
            f"pulls back along f_h ({a['along_kv']['mean']:.1f} N).",
            "the DTRT row's RMS feed-forward exceeds u_r's and K_v's, θ(u_r) > 90°, K_v along f_h < 0",
        ))  # fmt: skip
    if has("kv0", "fade4", "dtrt"):
        L.append(finding(
            v("kv0", "mu_pct") > v("dtrt", "mu_pct") and v("kv0", "success") < v("dtrt", "success")
            and v("fade4", "mu_pct") > v("dtrt", "mu_pct") and v("fade4", "success") >= SELECTION["success_min"],
            "K_v trades assistance for success",
            f": K_v 0 (the paper's law) {core('kv0')}; fading K_v as (2(1 − κ))⁴ keeps it while the robot "
            f"leads: {core('fade4')} (linear fade: {core('dtrt')}).",
            "K_v 0 has a higher μ(u_r) and a lower success than the linear fade; the ⁴ fade a higher μ(u_r) with "
            f"success ≥ {SELECTION['success_min']:g}%",
        ))  # fmt: skip
    if has("dtrt", "dtrt_la4", "dtrt_la8"):
        L.append(lookahead_finding(v, m, has, finding))
    if has("ideal_world", "dtrt"):
        L.append(
            finding(
                unassisted("ideal_world"),
                "The world's realism is not the cause",
                f": ideal world θ(u_r) {m('ideal_world', 'theta_deg')}°, μ(u_r) {m('ideal_world', 'mu_pct')}% "
                f"against the published world's {m('dtrt', 'theta_deg')}°, {m('dtrt', 'mu_pct')}%.",
                "the ideal world's DTRT row has θ(u_r) ≥ 90° and μ(u_r) ≤ 50% as well",
            )
        )
    if not learned_rows(rows):
        return [*L, ""] if len(L) > 4 else []
    pick, sel = select_row(rows)
    L += [
        "",
        "Selection (`phrc.selection`, declared before the rows ran): among the learned DTRT rows with success ≥ "
        f"{SELECTION['success_min']:g}% and collided ≤ {SELECTION['collided_max']:g}%, the highest μ(u_r); "
        "none: the paper-faithful loop (measured arm state, K_v 0). "
        + (
            f"Chosen: **{pick['label']}** ({core(pick['name'])}; {total(pick['name'])}): {sel.reason}."
            if pick
            else f"Not applied: its fallback row `{selection.PAPER_FAITHFUL}` has not run."
        ),
        "",
    ]
    return L if len(L) > 7 else []


def lookahead_finding(v, m, has, finding) -> str:
    """The lookahead rows' finding: the direction in which reading the forecasts 40 and 80 ms ahead moves
    DTRT's θ(u_r) and μ(u_r) against lookahead 0 ("helps": θ(u_r) lower and μ(u_r) higher at both; "hurts":
    the reverse at both), with the total force's direction beside, and the oracle at 40 ms where it ran."""
    T = closed_loop.TOTAL

    def direction(suffix: str) -> str | None:
        th = [v(n, "theta_deg" + suffix) - v("dtrt", "theta_deg" + suffix) for n in ("dtrt_la4", "dtrt_la8")]
        mu = [v(n, "mu_pct" + suffix) - v("dtrt", "mu_pct" + suffix) for n in ("dtrt_la4", "dtrt_la8")]
        if all(d < 0 for d in th) and all(d > 0 for d in mu):
            return "helps"
        if all(d > 0 for d in th) and all(d < 0 for d in mu):
            return "hurts"
        return None

    d_ur, d_tot = direction(""), direction(T)
    claim = f"Anticipation {d_ur or 'moves θ(u_r) and μ(u_r) one way'} on the paper's f_r"
    if d_ur and d_tot and d_tot != d_ur:
        claim += f"; on the total force it {d_tot}"
    oracle = ""
    if has("oracle", "oracle_la4"):
        oracle = (f" Oracle at 40 ms: θ(u_r) {m('oracle_la4', 'theta_deg')}° against {m('oracle', 'theta_deg')}° "
                  "at 0.")  # fmt: skip
    return finding(
        d_ur is not None,
        claim,
        f": lookahead 40/80 ms θ(u_r) {m('dtrt_la4', 'theta_deg')}/{m('dtrt_la8', 'theta_deg')}°, μ(u_r) "
        f"{m('dtrt_la4', 'mu_pct')}/{m('dtrt_la8', 'mu_pct')}% against {m('dtrt', 'theta_deg')}°, "
        f"{m('dtrt', 'mu_pct')}% at 0; on the total force θ(total) {m('dtrt_la4', 'theta_deg' + T)}/"
        f"{m('dtrt_la8', 'theta_deg' + T)}° against {m('dtrt', 'theta_deg' + T)}°.{oracle}",
        "at both lookaheads DTRT's θ(u_r) is lower and μ(u_r) higher than at 0 (helps), or both the reverse "
        "(hurts)",
    )


def markdown(rows: list[dict], meta: dict) -> str:
    L = [
        "# pHRC ablation: one change per row, the same DCGT loop and scenes (simulation)",
        "",
        meta["description"],
        "",
        "| row | " + " | ".join(lab for _, lab in FIELDS) + " |",
        "|" + "---|" * (len(FIELDS) + 1),
    ]
    for r in rows:
        L.append(
            f"| {r['label']} | " + " | ".join(closed_loop.fmt(r["aggregate"][k]) for k, _ in FIELDS) + " |"
        )
    L += [
        "| paper, DTRT (real UR5; its f_r: the u_r columns) | "
        + " | ".join(str(PAPER_DTRT.get(k, "–")) for k, _ in FIELDS)
        + " |",
        "",
        "## The robot force's parts (N; RMS over the episode, mean component along f_h over the guided samples)",
        "",
        "| row | " + " | ".join(lab for _, lab in PART_FIELDS) + " |",
        "|" + "---|" * (len(PART_FIELDS) + 1),
    ]
    for r in rows:
        L.append(
            f"| {r['label']} | "
            + " | ".join(closed_loop.fmt(r["aggregate"][k]) for k, _ in PART_FIELDS)
            + " |"
        )
    L += ["", *findings(rows), "Rows not run: " + (", ".join(meta["skipped"]) or "none") + ".", ""]
    return "\n".join(L)


def plot(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dtrt_jax.plots import save_figure

    keys = (
        ("theta_deg", "θ(u_r) [deg]"),
        ("mu_pct", "μ(u_r) [%]"),
        ("i_asst", "I_ASST(u_r) [N]"),
        ("w", "W [J]"),
    )
    fig, axes = plt.subplots(1, 4, figsize=(20, 0.35 * len(rows) + 2))
    y = np.arange(len(rows))
    for ax, (k, lab) in zip(axes, keys, strict=True):
        paper = PAPER_DTRT[k]
        m = [r["aggregate"][k]["mean"] for r in rows]
        ci = [r["aggregate"][k]["ci"] for r in rows]
        oracle = [r["variant"]["human"] in forecast_dcgt.HUMAN_ORACLES for r in rows]
        ax.barh(y, m, xerr=ci, color=["C1" if o else "C0" for o in oracle])
        if k + closed_loop.TOTAL in rows[0]["aggregate"]:
            tot = [r["aggregate"][k + closed_loop.TOTAL]["mean"] for r in rows]
            ax.plot(tot, y, "k|", ms=9, label="total force")
        ax.axvline(paper, color="k", ls="--", lw=1, label="paper, DTRT")
        ax.set_title(lab)
        ax.set_yticks(y, [r["label"] for r in rows] if ax is axes[0] else [""] * len(rows), fontsize=7)
        ax.invert_yaxis()
    axes[0].legend(fontsize=8)
    fig.suptitle("pHRC ablation (simulated avoid scenes, mean ± 95% CI of the paper's f_r, u_r; | total force; "
                 "orange: oracle rows)")  # fmt: skip
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def run(cfg: Config) -> dict:
    enable_compilation_cache(cfg.cache)
    deadline = resumable.Deadline(cfg.deadline_s)
    rows, skipped = [], []
    for name in cfg.rows:
        v = BY_NAME[name]
        if v.robot == "relative" and cfg.relative_robot is None:
            skipped.append(f"{name} (no --relative-robot)")
            continue
        if not cfg.aggregate_only:
            run_row(v, cfg, deadline)
        per = chunked.load_chunked(cfg.out, CHUNKS, name, cfg.seed)
        if per is None or per["index"].size < cfg.n:
            skipped.append(f"{name} (chunks missing)")
            continue
        try:
            agg = aggregate(per)
        except ValueError as e:
            raise SystemExit(f"{name} ({cfg.out / CHUNKS}/{name}_s{cfg.seed}_*): {e}") from None
        rows.append({"name": name, "label": v.label, "variant": dataclasses.asdict(v), "episodes": int(per["index"].size),
                     "seconds": per["seconds"], "aggregate": agg})  # fmt: skip
    backend = runner.resolve_backend(cfg.backend)
    meta = {
        "description": (
            f"{cfg.n} random avoid scenes per row (seed {cfg.seed}, {cfg.duration:g} s each), the same for every "
            f"row; {backend} backend on {jax.devices()[0].device_kind} ({os.cpu_count()} cores). Mean ± 95% CI "
            "(Student t). θ, I_ASST, μ over the human-guided samples with |f_h| > 1 N and |f_r| > 0.1 N, on two "
            f"definitions of f_r: {closed_loop.BASIS} W over the whole episode (applied force, "
            "exact velocity). DTRT's branches: "
            f'`{cfg.dtrt_dir}`. The world: `config.sim_preset` "published" unless the row says otherwise.'
        ),
        "config": dataclasses.asdict(cfg),
        "skipped": skipped,
        "machine": {"device": str(jax.devices()[0]), "platform": platform.platform(), "jax": jax.__version__},
    }
    report = {"meta": meta, "paper": PAPER_DTRT, "rows": rows}
    write_text(cfg.out / "phrc_ablation.json", json.dumps(report, indent=1, default=str))
    write_text(cfg.out / "phrc_ablation.md", markdown(rows, meta))
    if rows:
        try:
            print("wrote", plot(rows, cfg.out / "phrc_ablation.png"))
        except ImportError as e:
            print(f"figure skipped ({e})")
    for r in rows:
        print(closed_loop.summary_line(r["label"], r["aggregate"]))
    return report


if __name__ == "__main__":
    run(tyro.cli(Config))
