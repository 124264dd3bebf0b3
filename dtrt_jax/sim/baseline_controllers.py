"""The pHRC baselines as simulator controllers (`sim.interface.Controller`), with their estimators passed in
as functions (``sim`` never imports models; `dtrt_jax.methods` assembles them).

- `intent_reference_controller` (Cremer et al. 2020): an online intent estimator gives the robot's
  reference x_m each tick; x_m feeds the same reference model + DLS-IK inner loop as the other methods
  (in the original, a neuroadaptive force controller). Reference model, x_m held over the tick:

      M ẍ + D ẋ + K (x − x_m) = f_h,      f_r = −K (x − x_m) − D ẋ   (the robot's effort in the model)

- `bayes_assist_controller` ("Ma & Cheng (reconstructed)"): every 100 Hz tick a Bayesian next-step
  prediction (Δ̂, Σ) from the last W samples of [x, ẋ, f_h]; x̂_{t+1} = x + Δ̂, c = exp(−tr Σ/σ_c²) and

      M ẍ + D ẋ = f_h + c K_r (x̂_{t+1} − x),      f_r = c K_r (x̂_{t+1} − x)

- `forecast_dcgt_controller` (Franceschi et al. 2023): a 50 Hz forecast of the human's trajectory (LSTM+FC)
  is the human's reference, the task's minimum-jerk nominal path the robot's; DCGT role allocation and the
  closed-loop admittance step (`control.admittance`) arbitrate, as DTRT does with its two branches.

All three discretise their reference model exactly over the 10 ms control period (f_h and the reference
held). States are NamedTuples; the ring buffers hold [x, ẋ, f_h] (9,) samples, oldest first, repeating
the first sample before the episode start (the arm at rest).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from dtrt_jax.control import admittance, impedance
from dtrt_jax.control.dcgt import DCGTParams, RefPoint
from dtrt_jax.sim.interface import Command, Controller, Observation, Task


def _sample(obs: Observation) -> jax.Array:
    return jnp.concatenate([obs.x, obs.xd, obs.f_h])


def _push(buf: jax.Array, sample: jax.Array, first: jax.Array) -> jax.Array:
    """Append ``sample`` to the ring buffer (H, 9); on the first call fill it with the sample."""
    return jnp.where(first, jnp.broadcast_to(sample, buf.shape), jnp.concatenate([buf[1:], sample[None]]))


# --------------------------------------------------------------------------------------------------------
# Cremer: intent estimate -> reference x_m -> reference model
# --------------------------------------------------------------------------------------------------------


class IntentReferenceState(NamedTuple):
    estimator: Any
    model: impedance.ImpedanceState
    """e = x_c − x_m, ė = ẋ_c of the commanded point about the (held) reference"""
    x_c: jax.Array
    """(3,) commanded point, m"""
    transition: tuple


def intent_reference_controller(
    dt: float,
    estimator_init: Callable[[Any, Observation], Any],
    estimator_step: Callable[[Any, Any, Observation], tuple[Any, jax.Array, jax.Array]],
) -> Controller:
    """params = (estimator params, `control.impedance.ImpedanceParams`).

    ``estimator_init(est_params, obs0) -> est_state``; ``estimator_step(est_params, est_state, obs) ->
    (est_state, x_m (3,) the robot's reference, x_next (3,) the one-step prediction of x)``. The command's
    aux is x_next (recorded per tick); x_ref is x_m; kappa is 0 (no role allocation)."""

    def init(params, task: Task, obs0: Observation):
        est_params, imp = params
        trans = impedance.discretise(imp, dt)
        return IntentReferenceState(estimator_init(est_params, obs0), impedance.init_state(), obs0.x, trans)

    def step(params, state: IntentReferenceState, obs: Observation):
        est_params, imp = params
        est, x_m, x_next = estimator_step(est_params, state.estimator, obs)
        # re-anchor the model at this tick's reference: same commanded point and velocity
        e = state.x_c - x_m
        model, f_r = impedance.step(
            imp, impedance.ImpedanceState(e, state.model.de), obs.f_h, dt, state.transition
        )
        x_c = x_m + model.e
        cmd = Command(x_cmd=x_c, f_r=f_r, kappa=jnp.zeros((), obs.x.dtype), x_ref=x_m, aux=x_next)
        return IntentReferenceState(est, model, x_c, state.transition), cmd

    return Controller(init, step, None)


# --------------------------------------------------------------------------------------------------------
# Ma & Cheng (reconstructed): confidence-weighted next-step assistance under full-time human guidance
# --------------------------------------------------------------------------------------------------------


class BayesAssistParams(NamedTuple):
    """model: the predictor's parameters (any pytree); mass, damping, k_r, sigma_c2: () arrays
    (kg, N s/m, N/m, m²); seed: () int, the MC-dropout keys' seed."""

    model: Any
    mass: jax.Array
    damping: jax.Array
    k_r: jax.Array
    sigma_c2: jax.Array
    seed: jax.Array


class BayesAssistState(NamedTuple):
    buf: jax.Array
    """(W, 9)"""
    count: jax.Array
    x_c: jax.Array
    xd_c: jax.Array


def assist_step(
    mass, damping, k_r, x, xd, f_h, x_next_hat, c, dt: float
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One control period of M ẍ + D ẋ = f_h + c K_r (x̂_{t+1} − x), f_h, c and x̂_{t+1} held, exactly:
    in e = x − x̂_{t+1} it is M ë + D ė + c K_r e = f_h (`control.impedance.step` with stiffness c K_r).
    x, xd, f_h, x_next_hat: (3,); c: (). Returns (x⁺, ẋ⁺, f_r = c K_r (x̂_{t+1} − x) at the period's start)."""
    k = c * k_r
    ones = jnp.ones((3,), x.dtype)
    ip = impedance.ImpedanceParams(mass * ones, damping * ones, k * ones)
    state, _ = impedance.step(ip, impedance.ImpedanceState(x - x_next_hat, xd), f_h, dt)
    return state.e + x_next_hat, state.de, k * (x_next_hat - x)


def bayes_assist_controller(
    dt: float, predict: Callable[[Any, jax.Array, jax.Array], tuple[jax.Array, jax.Array]], window: int
) -> Controller:
    """params = `BayesAssistParams`. ``predict(model_params, window (W, 9), key) -> (Δ̂ (3,) m, diag Σ (3,)
    m²)``: the next-step displacement and its predictive variance. aux = (x̂_{t+1} (3,), c ()); x_ref =
    x̂_{t+1}; kappa = 0 (no role allocation: full-time human guidance)."""

    def init(params: BayesAssistParams, task: Task, obs0: Observation):
        buf = jnp.broadcast_to(_sample(obs0), (window, 9))
        return BayesAssistState(buf, jnp.zeros((), jnp.int32), obs0.x, jnp.zeros_like(obs0.x))

    def step(params: BayesAssistParams, state: BayesAssistState, obs: Observation):
        buf = _push(state.buf, _sample(obs), state.count == 0)
        key = jax.random.fold_in(jax.random.key(params.seed), state.count)
        delta, var = predict(params.model, buf, key)
        x_hat = obs.x + delta
        c = jnp.exp(-jnp.sum(var) / params.sigma_c2)
        x_c, xd_c, f_r = assist_step(
            params.mass, params.damping, params.k_r, state.x_c, state.xd_c, obs.f_h, x_hat, c, dt
        )
        cmd = Command(x_cmd=x_c, f_r=f_r, kappa=jnp.zeros((), obs.x.dtype), x_ref=x_hat, aux=(x_hat, c))
        return BayesAssistState(buf, state.count + 1, x_c, xd_c), cmd

    return Controller(init, step, None)


# --------------------------------------------------------------------------------------------------------
# Franceschi: forecast of the human's trajectory vs the robot's nominal path under DCGT
# --------------------------------------------------------------------------------------------------------


class ForecastDCGTState(NamedTuple):
    task: Task
    model: admittance.AdmittanceState
    buf: jax.Array
    """(H, 9)"""
    count: jax.Array
    age: jax.Array
    """() ticks since the forecast's newest sample"""
    prev: jax.Array
    """(2, 3) the positions at τ = −1, 0 of the forecast"""
    forecast: jax.Array
    """(F, 3) absolute positions at the F ticks after its newest sample"""


def forecast_point(prev: jax.Array, forecast: jax.Array, tau: jax.Array, dt: float) -> RefPoint:
    """Position, velocity and acceleration of P = [prev (2, 3); forecast (F, 3)] τ ticks after the newest
    sample (P[0] is τ = −1), central differences, τ clipped to [0, F − 1]. This is Franceschi's frozen
    evaluation; DTRT's runtime uses `control.admittance.forecast_reference`, which reads nothing behind the
    newest sample (the junction term here alternates f_r at 50 Hz; for Franceschi's forecasts the forward
    stencil was measured worse: 10/16 successes against 15/16 on the CPU protocol, because its LSTM+FC's
    absolute first step lies mm off the measured sample and the forward difference makes that velocity)."""
    P = jnp.concatenate([prev, forecast], axis=0)
    i = jnp.clip(tau, 0, forecast.shape[0] - 1) + 1
    p0, pm, pp = P[i], P[i - 1], P[i + 1]
    return RefPoint(p0, (pp - pm) / (2.0 * dt), (pp - 2.0 * p0 + pm) / (dt * dt))


def forecast_dcgt_controller(
    dt: float,
    forecast_fn: Callable[[Any, jax.Array], jax.Array],
    history: int,
    horizon: int,
    every: int = 2,
    lookahead: int = 0,
    solver: str = "diagonal",
) -> Controller:
    """params = (forecast params, `control.dcgt.DCGTParams`).

    ``forecast_fn(p, buf (history, 9)) -> (horizon, 3)`` absolute positions at the ticks after the buffer's
    newest sample; it runs on every ``every``-th tick (50 Hz at 100 Hz: ticks 0, 2, 4, ..., the simulator's
    predictor periods). The human's reference at a tick is the latest forecast ``age + lookahead`` ticks
    after its newest sample; the robot's is the task's minimum-jerk nominal path at the tick. aux = the
    forecast (horizon, 3)."""

    def init(params, task: Task, obs0: Observation):
        buf = jnp.broadcast_to(_sample(obs0), (history, 9))
        z = jnp.zeros((), jnp.int32)
        return ForecastDCGTState(
            task,
            admittance.initial_state(obs0.x),
            buf,
            z,
            z,
            jnp.broadcast_to(obs0.x, (2, 3)),
            jnp.broadcast_to(obs0.x, (horizon, 3)),
        )

    def step(params, state: ForecastDCGTState, obs: Observation):
        fc_params, dc = params
        buf = _push(state.buf, _sample(obs), state.count == 0)
        predicted = state.count % every == 0
        y_h = jax.lax.cond(
            predicted,
            lambda b: forecast_fn(fc_params, b).astype(state.forecast.dtype),
            lambda b: state.forecast,
            buf,
        )
        prev = jnp.where(predicted, buf[-2:, :3], state.prev)
        age = jnp.where(predicted, 0, state.age + 1)
        task = state.task
        x_n, v_n, a_n = impedance.minimum_jerk(task.start, task.goal, task.duration, obs.t)
        ref = admittance.Reference(
            human=forecast_point(prev, y_h, age + lookahead, dt), robot=RefPoint(x_n, v_n, a_n)
        )
        model, f_r, info = admittance.admittance_step(dc, state.model, obs.f_h, ref, dt=dt, solver=solver)
        cmd = Command(x_cmd=model.x, f_r=f_r, kappa=info.kappa, x_ref=info.x_ref, aux=y_h)
        return ForecastDCGTState(task, model, buf, state.count + 1, age, prev, y_h), cmd

    return Controller(init, step, None)


__all__ = [
    "BayesAssistParams",
    "DCGTParams",
    "assist_step",
    "bayes_assist_controller",
    "forecast_dcgt_controller",
    "forecast_point",
    "intent_reference_controller",
]
