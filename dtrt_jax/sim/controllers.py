"""Controllers for the simulator in the `sim.interface.Controller` form.

- `impedance_controller`: plain impedance about the task's minimum-jerk nominal reference
  (`control.impedance`, M e'' + D e' + K e = f_h): the paper's "impedance control" baseline and the
  controller the recordings are made with.
- `reference_controller`: position control along the nominal reference, ignoring the human (inner-loop
  tracking test; the "robot alone" reference).
- `with_predictor`: adds a 50 Hz trajectory predictor to any controller — a ring buffer of the last
  ``history`` samples of [x, xd, f_h] and a forecast refreshed by ``predict`` — for benchmarks and for
  estimators that only forecast; the forecast is recorded per tick in ``Command.aux``.
- `constant_velocity_predictor`: a real (small, jit-able) predictor for that hook.
- `dcgt_controller`: DCGT role allocation + the closed-loop admittance step (`control.admittance`), with
  both players' references from a ``reference_fn`` (default: the task's nominal path for both, i.e. DCGT
  without a predictor). DTRT plugs in by supplying the two branches' forecasts through ``predict`` and a
  ``reference_fn`` that evaluates them at the tick (issue 7).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from dtrt_jax.control import admittance, impedance
from dtrt_jax.control.dcgt import RefPoint
from dtrt_jax.sim.interface import Command, Controller, Observation, Task


class ImpedanceControllerState(NamedTuple):
    task: Task
    model: impedance.ImpedanceState
    transition: tuple
    """(Phi (3, 2, 2), Gamma (3, 2)) of the reference model, computed once per episode from the params"""


def nominal_path(task: Task, t: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """The task's minimum-jerk path start -> goal: position, velocity, acceleration (3,) at time t."""
    return impedance.minimum_jerk(task.start, task.goal, task.duration, t)


def impedance_controller(dt: float, path: Callable | None = None) -> Controller:
    """Plain impedance control; params = `control.impedance.ImpedanceParams` (traced leaves).

    x_cmd(t + dt) = x_ref(t + dt) + e(t + dt), with e from the exact ZOH step of the reference model driven
    by the measured f_h; f_r = -(K e + D e'); kappa = 0. ``path(task, t) -> (x, xd, xdd)`` is the reference
    (default `nominal_path`; e.g. a circle for the drawing experiment).
    """
    path = nominal_path if path is None else path

    def init(params, task: Task, obs0: Observation):
        x_ref0, _, _ = path(task, obs0.t)
        transition = impedance.discretise(params, dt)
        return ImpedanceControllerState(task, impedance.init_state(obs0.x - x_ref0), transition)

    def step(params, state: ImpedanceControllerState, obs: Observation):
        task = state.task
        x_ref, _, _ = path(task, obs.t)
        x_next, _, _ = path(task, obs.t + dt)
        model, f_r = impedance.step(params, state.model, obs.f_h, dt, state.transition)
        cmd = Command(x_cmd=x_next + model.e, f_r=f_r, kappa=jnp.zeros((), obs.x.dtype), x_ref=x_ref)
        return state._replace(model=model), cmd

    return Controller(init, step, None)


def reference_controller(dt: float) -> Controller:
    """Track the nominal minimum-jerk reference exactly (no admittance); params unused (pass ())."""

    def init(params, task: Task, obs0: Observation):
        return task

    def step(params, task: Task, obs: Observation):
        x_ref, _, _ = impedance.minimum_jerk(task.start, task.goal, task.duration, obs.t)
        x_next, _, _ = impedance.minimum_jerk(task.start, task.goal, task.duration, obs.t + dt)
        zero3 = jnp.zeros_like(obs.x)
        return task, Command(x_cmd=x_next, f_r=zero3, kappa=jnp.zeros((), obs.x.dtype), x_ref=x_ref)

    return Controller(init, step, None)


class PredictorState(NamedTuple):
    inner: Any
    history: jnp.ndarray
    """(H, 9) last H samples of [x, xd, f_h], oldest first"""
    forecast: jnp.ndarray
    """(F, 3) positions for the F ticks after the newest sample at the last predict call"""


def with_predictor(
    controller: Controller,
    predictor: Callable[[Any, jnp.ndarray], jnp.ndarray],
    history: int = 8,
    horizon: int = 12,
) -> Controller:
    """Wrap ``controller`` with a 50 Hz predictor hook.

    ``predictor(pred_params, history (H, 9)) -> forecast (F, 3)``; the wrapped controller's params are the
    pair ``(inner_params, pred_params)``. ``step`` pushes the sample into the ring buffer, then runs the
    inner step; the command's ``aux`` is the current forecast (F, 3), so the predictor's work is part of the
    recorded result (and cannot be optimised away).
    """

    def init(params, task, obs0):
        inner_params, _ = params
        sample = jnp.concatenate([obs0.x, obs0.xd, obs0.f_h])
        hist = jnp.broadcast_to(sample, (history, sample.shape[0]))
        return PredictorState(
            controller.init(inner_params, task, obs0), hist, jnp.broadcast_to(obs0.x, (horizon, 3))
        )

    def predict(params, state: PredictorState, obs):
        _, pred_params = params
        return state._replace(forecast=predictor(pred_params, state.history).astype(state.forecast.dtype))

    def step(params, state: PredictorState, obs):
        inner_params, _ = params
        sample = jnp.concatenate([obs.x, obs.xd, obs.f_h])
        hist = jnp.concatenate([state.history[1:], sample[None]], 0)
        inner, cmd = controller.step(inner_params, state.inner, obs)
        return PredictorState(inner, hist, state.forecast), cmd._replace(aux=state.forecast)

    return Controller(init, step, predict)


def constant_velocity_predictor(dt: float, horizon: int = 12):
    """``predictor(_, history (H, 9)) -> (F, 3)``: the last position carried forward with the last backward-
    difference velocity (DESIGN §4.1's constant-velocity reference), at the control rate ``dt``."""

    def predictor(_, hist):
        x_last, x_prev = hist[-1, :3], hist[-2, :3]
        v = (x_last - x_prev) / dt
        steps = jnp.arange(1, horizon + 1, dtype=hist.dtype)[:, None]
        return x_last[None, :] + steps * dt * v[None, :]

    return predictor


class DCGTControllerState(NamedTuple):
    task: Task
    model: admittance.AdmittanceState
    aux: Any
    """whatever ``predict`` keeps (forecasts); () without a predictor"""


def nominal_reference(task: Task, aux, t) -> admittance.Reference:
    """Both players track the task's minimum-jerk nominal path (no predictor)."""
    x, v, a = impedance.minimum_jerk(task.start, task.goal, task.duration, t)
    return admittance.Reference.shared(RefPoint(x, v, a))


def dcgt_controller(
    dt: float,
    solver: str = "diagonal",
    reference_fn: Callable = nominal_reference,
    predict: Callable | None = None,
    aux_init: Callable | None = None,
) -> Controller:
    """DCGT role allocation in the simulator; params = `control.dcgt.DCGTParams` (alpha, kappa_gap, Q, R,
    M, D, K: traced leaves, so sweeps vmap over them and gradients flow into them).

    ``reference_fn(task, aux, t) -> admittance.Reference`` gives both players' references at the tick;
    ``predict(params, aux, obs) -> aux`` (optional) refreshes ``aux`` at 50 Hz, ``aux_init(params, task,
    obs0) -> aux`` makes the first one. The command is the admittance state at t + dt; f_r, kappa and the
    blended x_ref come from the step's info.
    """

    def init(params, task: Task, obs0: Observation):
        aux = () if aux_init is None else aux_init(params, task, obs0)
        return DCGTControllerState(task, admittance.initial_state(obs0.x), aux)

    def step(params, state: DCGTControllerState, obs: Observation):
        ref = reference_fn(state.task, state.aux, obs.t)
        model, f_r, info = admittance.admittance_step(params, state.model, obs.f_h, ref, dt=dt, solver=solver)
        cmd = Command(x_cmd=model.x, f_r=f_r, kappa=info.kappa, x_ref=info.x_ref)
        return state._replace(model=model), cmd

    hook = None
    if predict is not None:

        def hook(params, state: DCGTControllerState, obs: Observation):
            return state._replace(aux=predict(params, state.aux, obs))

    return Controller(init, step, hook)
