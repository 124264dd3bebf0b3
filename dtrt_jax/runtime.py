"""The online DTRT estimator (DESIGN §2, §6): one pure, jit-able step per 100 Hz sample.

    rt, params = load_runtime("checkpoints/dtrt_phrc")            # both branches + DCGT parameters
    state = rt.init(x0)                                            # at rest at x0 (3,) m
    state, out = rt.step(params, state, x, xd, f_h)                # jax.jit(rt.step); one call per sample
                        # (jit compiles twice: for init's uncommitted state and for the returned one)
    robot.command(out.x_cmd)                                       # commanded position for t + dt

Per call (sample k at t_k, Δt = 1/control_hz = 10 ms):

1. the sample (x (3,) m, ẋ (3,) m/s, f_h (3,) N, base frame) enters a ring buffer of the last
   ``t_obs + 2`` samples (oldest first; before the first sample the buffer repeats it: the arm at rest);
2. on every ``control_hz / predictor_hz``-th call (k = 0, 2, 4, ... at 50 Hz: ``lax.cond``) both branches
   forecast from the buffer: the robot branch from the motion features [x, ẋ] (absolute position
   included), the human branch from [x, ẋ, f_h] -- exactly the features of `data/phrc_windows.py`
   (backward differences of x; ẋ is kept in the buffer for the caller's use but the models, trained on
   positions, derive their velocity from x as in training). Forecasts Ŷ_r, Ŷ_h: (T_fut, 3) absolute
   positions at the T_fut samples after the newest one; between forecasts the last one is kept;
3. each branch's reference at this tick (DESIGN §6: "the latest forecast evaluated at that tick's time",
   velocity from the forecast's differences): the forecast trajectory Q = [x_p, Ŷ_1 .. Ŷ_F] (p the
   forecast's newest sample: its anchor, the origin the branches predict from; Q indexed by τ = 0 .. F),
   τ = age + lookahead ticks (age = k − p, ``lookahead`` a config field, default 0: the forecast at the
   tick's own time; the admittance step carries the reference's local motion to t + Δt), evaluated as the
   quadratic through Q(c−1), Q(c), Q(c+1), c = clip(τ, 1, F − 1): position Q(τ), velocity
   (Q(c+1) − Q(c−1)) / 2Δt + a (τ − c) Δt, acceleration a = (Q(c+1) − 2Q(c) + Q(c−1)) / Δt² (τ clipped to
   [0, F]; at τ = 0 the velocity is the second-order forward difference (−3Q(0) + 4Q(1) − Q(2)) / 2Δt):
   `control.admittance.forecast_reference`, which never reaches behind the anchor into the measured
   history (its docstring says why);
4. DCGT (`control.admittance.admittance_step`): κ(f_h), Y_ref = Q_κ⁻¹(Q_h Ŷ_h + Q_r Ŷ_r) (eq. 9), the game's
   gains (per-axis closed form by default; ``solver="general"``: the structured-doubling CARE solver),
   f_r = −K_r Y + M ẍ_ref + D ẋ_ref with K_r the game's gains plus velocity tracking 2(1 − κ) K_v on
   ẋ − ẋ_ref (``cfg.dcgt.velocity_gain``, 1000 N s/m here, 0 in the paper), and the exact closed-loop step
   of the reference model to t + Δt.

Output (`RuntimeOutput`): Ŷ_r, Ŷ_h (T_fut, 3) m; κ (); 1 − κ (); Y_ref (6,) = [x_ref, ẋ_ref] m, m/s; f_r (3,)
N; x_cmd, xd_cmd (3,) the reference model's state at t + Δt (what the inner robot controller tracks);
predicted () bool (this call ran the branches). State (`RuntimeState`): a NamedTuple pytree.

The step is written for one arm; ``jax.vmap`` it for many (the simulator does). The sim controller built
on it (`dtrt_controller`) is a `sim.interface.Controller`, so `sim/` never imports models.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dtrt_jax import config as C
from dtrt_jax.control import admittance, dcgt, riccati
from dtrt_jax.data import windows


class RuntimeState(NamedTuple):
    buf: jax.Array
    """(t_obs + 2, 9) last samples [x, ẋ, f_h], oldest first"""
    count: jax.Array
    """() int32 samples seen so far"""
    age: jax.Array
    """() int32 samples since the forecasts' newest sample"""
    anchor: jax.Array
    """(3,) x_p: the forecasts' newest sample, their origin (τ = 0)"""
    y_r: jax.Array
    """(T_fut, 3) robot-branch forecast, absolute m"""
    y_h: jax.Array
    """(T_fut, 3) human-branch forecast, absolute m"""
    model: admittance.AdmittanceState
    """commanded point of the reference model"""


class RuntimeOutput(NamedTuple):
    y_r: jax.Array
    y_h: jax.Array
    kappa: jax.Array
    one_minus_kappa: jax.Array
    y_ref: jax.Array
    f_r: jax.Array
    x_cmd: jax.Array
    xd_cmd: jax.Array
    predicted: jax.Array


class RuntimeParams(NamedTuple):
    """Traced parameters: the two branches' weights and the DCGT parameters (`control.dcgt.DCGTParams`)."""

    robot: Any
    human: Any
    dcgt: dcgt.DCGTParams


class Runtime(NamedTuple):
    """init(x0, xd0=None, f0=None) -> RuntimeState; step(params, state, x, xd, f_h) -> (state, output)."""

    init: Any
    step: Any
    cfg: C.RuntimeConfig
    t_obs: int
    t_fut: int
    dt: float


class Branch(NamedTuple):
    """What the runtime needs of one trained branch: ``most_likely(params, history) -> (B, T_fut, 3)``
    relative to the last observed point, its window sizes and its rate."""

    most_likely: Any
    t_obs: int
    t_fut: int
    rate_hz: float
    n_extra: int


def history_from_buffer(buf: jax.Array, t_obs: int, dt: float, n_extra: int) -> windows.History:
    """The model input of a (t_obs + 2, 9) buffer as a batch-1 `windows.History` (as `windows.cut_window`)."""
    pos = buf[:, :3]
    v, a = windows.causal_derivatives(pos, dt)
    p = pos[windows.HISTORY_PAD :]
    origin = p[-1]
    extra = buf[windows.HISTORY_PAD :, 6 : 6 + n_extra]
    return windows.History(
        (p - origin)[None], v[None], a[None], origin[None], extra[None] if n_extra else extra[None, :, :0]
    )


def make_runtime(robot: Branch, human: Branch, cfg: C.RuntimeConfig = C.RuntimeConfig()) -> Runtime:
    """The estimator for two trained branches (see the module docstring). Both branches must share T_obs,
    T_fut and run at the control rate (``cfg.dcgt.control_hz``)."""
    dc = cfg.dcgt
    if robot.t_obs != human.t_obs or robot.t_fut != human.t_fut:
        raise ValueError(
            f"the branches' windows differ: robot {robot.t_obs}->{robot.t_fut}, human {human.t_obs}->{human.t_fut}"
        )
    for name, b in (("robot", robot), ("human", human)):
        if abs(b.rate_hz - dc.control_hz) > 1e-6:
            raise ValueError(
                f"the {name} branch runs at {b.rate_hz:g} Hz but the runtime feeds it every {dc.control_hz:g} "
                "Hz sample; train it on windows at the control rate (PHRCWindowConfig.stride = 1)"
            )
    ratio = dc.control_hz / dc.predictor_hz
    if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise ValueError(f"control_hz {dc.control_hz} must be a multiple of predictor_hz {dc.predictor_hz}")
    every = int(round(ratio))
    t_obs, t_fut = robot.t_obs, robot.t_fut
    dt = 1.0 / dc.control_hz
    H = t_obs + windows.HISTORY_PAD
    if human.n_extra != 3:
        raise ValueError(f"the human branch must read the 3 force channels, it reads {human.n_extra}")
    opts = riccati.CareOptions()

    def init(x0, xd0=None, f0=None) -> RuntimeState:
        x0 = jnp.asarray(x0, jnp.float32)
        xd0 = jnp.zeros_like(x0) if xd0 is None else jnp.asarray(xd0, jnp.float32)
        f0 = jnp.zeros_like(x0) if f0 is None else jnp.asarray(f0, jnp.float32)
        sample = jnp.concatenate([x0, xd0, f0])
        still = jnp.broadcast_to(x0, (t_fut, 3))
        return RuntimeState(
            buf=jnp.broadcast_to(sample, (H, 9)),
            count=jnp.zeros((), jnp.int32),
            age=jnp.zeros((), jnp.int32),
            anchor=x0,
            y_r=still,
            y_h=still,
            model=admittance.initial_state(x0),
        )

    def forecast(params: RuntimeParams, buf):
        h_r = history_from_buffer(buf, t_obs, dt, 0)
        h_h = history_from_buffer(buf, t_obs, dt, 3)
        y_r = robot.most_likely(params.robot, h_r)[0] + h_r.origin[0]
        y_h = human.most_likely(params.human, h_h)[0] + h_h.origin[0]
        return y_r.astype(jnp.float32), y_h.astype(jnp.float32)

    def step(params: RuntimeParams, state: RuntimeState, x, xd, f_h):
        x, xd, f_h = (jnp.asarray(a, jnp.float32) for a in (x, xd, f_h))
        sample = jnp.concatenate([x, xd, f_h])
        # the first call replaces the at-rest padding of init with this sample (the arm at rest there)
        buf = jnp.where(
            state.count == 0,
            jnp.broadcast_to(sample, state.buf.shape),
            jnp.concatenate([state.buf[1:], sample[None]]),
        )
        predicted = state.count % every == 0
        y_r, y_h = jax.lax.cond(predicted, forecast, lambda p, b: (state.y_r, state.y_h), params, buf)
        anchor = jnp.where(predicted, buf[-1, :3], state.anchor)
        age = jnp.where(predicted, 0, state.age + 1)
        tau = age + cfg.lookahead
        ref = admittance.Reference(
            human=admittance.forecast_reference(anchor, y_h, tau, dt),
            robot=admittance.forecast_reference(anchor, y_r, tau, dt),
        )
        model, f_r, info = admittance.admittance_step(
            params.dcgt, state.model, f_h, ref, dt=dt, solver=dc.solver, opts=opts
        )
        out = RuntimeOutput(
            y_r=y_r,
            y_h=y_h,
            kappa=info.kappa,
            one_minus_kappa=info.one_minus_kappa,
            y_ref=jnp.concatenate([info.x_ref, info.xd_ref]),
            f_r=f_r,
            x_cmd=model.x,
            xd_cmd=model.xd,
            predicted=predicted,
        )
        new = RuntimeState(buf, state.count + 1, age, anchor, y_r, y_h, model)
        return new, out

    return Runtime(init, step, cfg, t_obs, t_fut, dt)


# --------------------------------------------------------------------------------------------------------
# loading trained branches (the impure edge: checkpoint I/O through training.predictor)
# --------------------------------------------------------------------------------------------------------


def load_branch(directory: str | Path) -> tuple[Branch, Any]:
    """(Branch, params) of a trained checkpoint directory (``dtrt phrc train`` output or shipped)."""
    from dtrt_jax.training import predictor

    fns, params, meta = predictor.load_params(directory)
    wcfg = meta["window_config"]
    n_extra = len(meta["stats"]["in_mean"]) - 9
    return Branch(
        fns.most_likely, int(wcfg["t_obs"]), int(wcfg["t_fut"]), float(meta["rate_hz"]), n_extra
    ), params


def load_runtime(
    checkpoint_dir: str | Path = "checkpoints/dtrt_phrc", cfg: C.RuntimeConfig = C.RuntimeConfig()
) -> tuple[Runtime, RuntimeParams]:
    """The runtime of ``checkpoint_dir/robot`` and ``checkpoint_dir/human`` with ``cfg``, and its params."""
    d = Path(checkpoint_dir)
    robot, p_r = load_branch(d / "robot")
    human, p_h = load_branch(d / "human")
    rt = make_runtime(robot, human, cfg)
    return rt, RuntimeParams(p_r, p_h, dcgt.DCGTParams.from_config(cfg.dcgt))


# --------------------------------------------------------------------------------------------------------
# the simulator's DTRT controller (sim.interface.Controller; sim never imports models)
# --------------------------------------------------------------------------------------------------------


def dtrt_controller(rt: Runtime):
    """A `sim.interface.Controller` running the runtime at every 100 Hz tick (it schedules its own 50 Hz
    forecasts, in step with the simulator's predictor periods: ticks 0, 2, 4, ...). params = RuntimeParams.
    The command's ``aux`` is (Ŷ_r, Ŷ_h), recorded per tick."""
    from dtrt_jax.sim.interface import Command, Controller

    def init(params, task, obs0):
        return rt.init(obs0.x)

    def step(params, state, obs):
        state, out = rt.step(params, state, obs.x, obs.xd, obs.f_h)
        cmd = Command(
            x_cmd=out.x_cmd, f_r=out.f_r, kappa=out.kappa, x_ref=out.y_ref[:3], aux=(out.y_r, out.y_h)
        )
        return state, cmd

    return Controller(init, step, None)


def make_dtrt_controller(
    checkpoint_dir: str = "checkpoints/dtrt_phrc", cfg: C.RuntimeConfig = C.RuntimeConfig()
):
    """(Controller, params) of DTRT under DCGT for the simulator, from the trained branches in
    ``checkpoint_dir`` (``robot/`` and ``human/``)."""
    rt, params = load_runtime(checkpoint_dir, cfg)
    return dtrt_controller(rt), params


__all__ = [
    "Branch",
    "Runtime",
    "RuntimeOutput",
    "RuntimeParams",
    "RuntimeState",
    "dtrt_controller",
    "history_from_buffer",
    "load_runtime",
    "make_dtrt_controller",
    "make_runtime",
]
