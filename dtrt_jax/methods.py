"""The pHRC methods compared in the simulator: name -> (Controller, params) with models assembled here (`sim`
never imports models). Specs frozen for the comparison (issue 7; DESIGN §5.3), recorded with every result
through `SPECS`:

impedance
    Plain impedance control about the task's minimum-jerk nominal path (`sim.controllers.
    impedance_controller`), M = 10 kg, D = 100 N s/m, K = 200 N/m per axis; f_r = −(K e + D ė).
cremer — Cremer et al., T-RO 2020
    Online RBF intent estimator (`models/baselines/cremer.py`, CremerConfig defaults: 3n = 9 Gaussian RBF
    nodes, β = 1, random ±1 centres, bias; V and U heads adapted online with α = 1, k = 0.01, G = I,
    H = 0.1 I, weights U(±0.01); gains clipped to [0.01, 50]; force low-pass τ = 0.06 s; exact per-axis
    filtered-error step; law "lewis", see that module for why not DESIGN's literal "design" law). Robot
    reference x_m = x + clip(x̂_d − x, ±0.25 m) into the impedance reference model M ẍ + D ẋ + K(x − x_m) =
    f_h (M, D, K as impedance): the same inner loop as every method (the original: a neuroadaptive force
    controller). The robot has no task of its own: the simulated human guides full time
    (`HumanConfig.full_time`). One-step prediction for Table II: x̂_d + Δt ẋ̂_d.
ma_cheng — "Ma & Cheng (reconstructed)", T-RO 2024
    MC-dropout Bayesian MLP (`models/baselines/ma_cheng.py`; trained by `training/phrc_baselines.py`,
    shipped in checkpoints/ma_cheng_phrc/) over 0.1 s of [x, ẋ, f_h] predicting the next-step displacement
    with a predictive variance (20 samples); c = exp(−tr Σ/σ_c²) (σ_c² calibrated: c = ½ at the median
    validation tr Σ); full-time human guidance M ẍ + D ẋ = f_h + c K_r (x̂_{t+1} − x), M = 10, D = 100,
    K_r = 10⁴ N/m (= D/Δt: at c = 1 the assistance is D times the predicted velocity). The simulated human
    guides full time.
franceschi — Franceschi et al., IROS 2023
    LSTM+FC (3 × LSTM(250), checkpoints/franceschi_phrc/, trained by helper A on the same windows as DTRT's
    human branch) forecasts the human's trajectory at 50 Hz: the human's reference; the robot's reference
    is the task's minimum-jerk nominal path (its planned motion: Franceschi's robot has a task trajectory
    and no learned model of it); DCGT role allocation with the paper's parameters (DCGTConfig defaults)
    arbitrates (`sim.baseline_controllers.forecast_dcgt_controller`; the forecast evaluated at the tick with
    DTRT's `RuntimeConfig.lookahead`). Human guides only while detouring.
dtrt
    DTRT: both branches (checkpoints/dtrt_phrc/) under DCGT, `runtime.make_dtrt_controller`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

import jax.numpy as jnp

from dtrt_jax import config as C
from dtrt_jax.control import impedance
from dtrt_jax.control.dcgt import DCGTParams
from dtrt_jax.sim import baseline_controllers as bc
from dtrt_jax.sim import controllers
from dtrt_jax.sim.interface import Controller

METHODS = ("impedance", "cremer", "ma_cheng", "franceschi", "dtrt")
LABELS = {
    "impedance": "Impedance control",
    "cremer": "Cremer et al. 2020",
    "ma_cheng": "Ma & Cheng (reconstructed)",
    "franceschi": "Franceschi et al. 2023",
    "dtrt": "DTRT",
}
FULL_TIME_HUMAN = {"impedance": False, "cremer": True, "ma_cheng": True, "franceschi": False, "dtrt": False}
"""whether the simulated human guides the whole way (methods whose robot has no task of its own)"""


class Method(NamedTuple):
    name: str
    label: str
    controller: Controller
    params: Any
    full_time_human: bool
    spec: dict


def _spec_blocks() -> dict:
    """The frozen spec text of each method (the blocks of this module's docstring)."""
    lines = __doc__.splitlines()
    out, cur = {}, None
    for ln in lines:
        head = ln.split(" ", 1)[0].strip()
        if ln and not ln.startswith(" ") and head in METHODS:
            cur = head
            out[cur] = [ln]
        elif cur is not None:
            out[cur].append(ln)
    return {k: "\n".join(v).strip() for k, v in out.items()}


SPECS = _spec_blocks()


def sim_config(name: str, base: C.SimConfig = C.SimConfig()) -> C.SimConfig:
    """``base`` with the simulated human guiding full time where the method needs it."""
    full = FULL_TIME_HUMAN[check(name)]
    return dataclasses.replace(base, human=dataclasses.replace(base.human, full_time=full))


def dcgt_config(name: str, runtime_cfg: C.RuntimeConfig = C.RuntimeConfig()) -> C.DCGTConfig:
    """The DCGT configuration a DCGT method runs with by default: DTRT the online estimator's
    (``runtime_cfg.dcgt``, with velocity tracking), Franceschi the paper's values (its frozen controller)."""
    if check(name) not in ("dtrt", "franceschi"):
        raise ValueError(f"{name!r} is not a DCGT method (dtrt, franceschi)")
    return C.DCGTConfig() if name == "franceschi" else runtime_cfg.dcgt


def check(name: str) -> str:
    if name not in METHODS:
        raise ValueError(f"unknown pHRC method {name!r}; known: {list(METHODS)}")
    return name


def make_method(
    name: str,
    dt: float = 0.01,
    *,
    ma_cheng_dir: str | Path = "checkpoints/ma_cheng_phrc",
    franceschi_dir: str | Path = "checkpoints/franceschi_phrc",
    dtrt_dir: str | Path = "checkpoints/dtrt_phrc",
    cremer_cfg: C.CremerConfig = C.CremerConfig(),
    impedance_cfg: C.ImpedanceConfig = C.ImpedanceConfig(),
    dcgt_cfg: C.DCGTConfig | None = None,
    runtime_cfg: C.RuntimeConfig = C.RuntimeConfig(),
    seed: int = 0,
) -> Method:
    """The method's controller and params (loading its checkpoint where it has one).

    ``dcgt_cfg``: the DCGT of DTRT and Franceschi. By default DTRT uses the online estimator's
    (``runtime_cfg.dcgt``: the paper's values plus velocity tracking, which its receding-horizon robot
    reference needs) and Franceschi the paper's values (``DCGTConfig()``), as its controller was frozen: its
    robot reference is the task's nominal path, not re-anchored forecasts."""
    check(name)
    if dcgt_cfg is None and name in ("dtrt", "franceschi"):
        dcgt_cfg = dcgt_config(name, runtime_cfg)
    imp = impedance.params_from_config(impedance_cfg)
    spec = {"text": SPECS[name], "full_time_human": FULL_TIME_HUMAN[name]}
    if name == "impedance":
        ctrl, params = controllers.impedance_controller(dt), imp
        spec["impedance"] = dataclasses.asdict(impedance_cfg)
    elif name == "cremer":
        from dtrt_jax.models.baselines import cremer

        cp = cremer.make_params(cremer_cfg)
        st0 = cremer.init_state(cp, cremer_cfg)

        def est_init(p, obs0):
            return st0

        def est_step(p, st, obs):
            st, out = cremer.step(p, st, obs.x, obs.xd, obs.f_h, dt)
            return st, out.x_m, cremer.next_position(out, dt)

        ctrl = bc.intent_reference_controller(dt, est_init, est_step)
        params = (cp, imp)
        spec |= {"cremer": dataclasses.asdict(cremer_cfg), "impedance": dataclasses.asdict(impedance_cfg)}
    elif name == "ma_cheng":
        from dtrt_jax.training import phrc_baselines

        model, mparams, stats, meta = phrc_baselines.load_ma_cheng(ma_cheng_dir)

        def predict(p, window, key):
            return model.predict(p, stats, window, key)

        cfg = model.cfg
        ctrl = bc.bayes_assist_controller(dt, predict, cfg.window)
        f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        params = bc.BayesAssistParams(
            mparams, f32(cfg.mass), f32(cfg.damping), f32(cfg.k_r), f32(meta["sigma_c2"]), jnp.asarray(seed)
        )
        spec |= {"ma_cheng": meta["config"], "sigma_c2": meta["sigma_c2"], "checkpoint": str(ma_cheng_dir)}
    elif name == "franceschi":
        from dtrt_jax import runtime

        branch, fparams = runtime.load_branch(franceschi_dir)
        hist = branch.t_obs + 2

        def forecast(p, buf):
            h = runtime.history_from_buffer(buf, branch.t_obs, dt, branch.n_extra)
            return branch.most_likely(p, h)[0] + h.origin[0]

        every = int(round(dcgt_cfg.control_hz / dcgt_cfg.predictor_hz))
        # the forecast is evaluated at the tick exactly as DTRT's runtime does (same lookahead)
        ctrl = bc.forecast_dcgt_controller(
            dt,
            forecast,
            hist,
            branch.t_fut,
            every=every,
            lookahead=runtime_cfg.lookahead,
            solver=dcgt_cfg.solver,
        )
        params = (fparams, DCGTParams.from_config(dcgt_cfg))
        spec |= {
            "dcgt": dataclasses.asdict(dcgt_cfg),
            "lookahead": runtime_cfg.lookahead,
            "checkpoint": str(franceschi_dir),
        }
    else:
        from dtrt_jax import runtime

        rcfg = dataclasses.replace(runtime_cfg, dcgt=dcgt_cfg)
        ctrl, params = runtime.make_dtrt_controller(str(dtrt_dir), rcfg)
        spec |= {"runtime": dataclasses.asdict(rcfg), "checkpoint": str(dtrt_dir)}
    return Method(name, LABELS[name], ctrl, params, FULL_TIME_HUMAN[name], spec)


def available(name: str, **dirs) -> tuple[bool, str]:
    """Whether the method's checkpoint exists (``(True, "")`` or ``(False, why)``)."""
    need = {
        "ma_cheng": Path(dirs.get("ma_cheng_dir", "checkpoints/ma_cheng_phrc")) / "meta.json",
        "franceschi": Path(dirs.get("franceschi_dir", "checkpoints/franceschi_phrc")),
        "dtrt": Path(dirs.get("dtrt_dir", "checkpoints/dtrt_phrc")) / "human",
    }.get(check(name))
    if need is None or need.exists():
        return True, ""
    return False, f"{need} not found"


__all__ = ["LABELS", "METHODS", "Method", "SPECS", "available", "dcgt_config", "make_method", "sim_config"]
