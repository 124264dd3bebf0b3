"""One MJX physics step, ``step(m, d) -> d``, with the same values as ``mjx.step`` and a reverse-mode
derivative that holds the constraint response (contacts, joint limits) fixed.

Why. Differentiating ``mjx.step`` itself through an episode of the UR5 model gives NaN gradients. The model
always has constraint rows (six joint limits, the arm–obstacle contact candidates: 20 rows), inactive almost
always. Measured: NaN from tick 926–933 of a 10 s avoid episode (which tick depends on how the program is
compiled); still NaN with the contacts removed; finite with contacts and joint limits removed (but then MJX
skips the force sensor); finite with this step. The likely mechanism (inferred, not traced op by op): the
backward pass through collision detection, the constraint rows and the one-iteration Newton solver with its
line search multiplies zero cotangents by infinite partials (0·∞ = NaN).

What the derivative is. The forward pass is ``mjx.step``'s (`forward.forward`, then the model's
integrator), step for step: the same functions in the same order. For the derivative, collision detection
and the constraint rows are computed from ``stop_gradient(d)``, the solver's constraint force is held at
its value, and the constrained acceleration carries the tangent of the unconstrained one: d qacc ≈
d qacc_smooth. That is the exact derivative while no contact or joint limit is active (their force is then
identically zero near the state) — every step of a collision-free episode — and, during a contact, the
derivative with the contact's acceleration contribution held fixed.

Uses MJX's internal pipeline functions (`mujoco.mjx._src`; pinned mujoco-mjx 3.17.0): `tests` compare this
step with ``mjx.step`` so an MJX upgrade that changes the pipeline fails loudly.
"""

from __future__ import annotations

import jax
from mujoco.mjx._src import collision_driver, constraint, sensor, smooth, solver
from mujoco.mjx._src import forward as fwd
from mujoco.mjx._src.types import IntegratorType

_CONSTRAINT_FIELDS = (
    "contact",
    "efc_type",
    "efc_J",
    "efc_pos",
    "efc_margin",
    "efc_frictionloss",
    "efc_D",
    "efc_aref",
)
"""the `DataJAX` fields that collision detection and `constraint.make_constraint` write"""

_sg = jax.lax.stop_gradient


@jax.custom_jvp
def _value_with_tangent_of(carrier: jax.Array, value: jax.Array) -> jax.Array:
    """``value``, with the tangent (and so the cotangent) of ``carrier``."""
    del carrier
    return value


@_value_with_tangent_of.defjvp
def _value_with_tangent_of_jvp(primals, tangents):
    return primals[1], tangents[0]


def _position(m, d):
    """`forward.fwd_position` with collision and constraint rows from ``stop_gradient(d)``."""
    d = smooth.kinematics(m, d)
    d = smooth.com_pos(m, d)
    d = smooth.camlight(m, d)
    d = smooth.tendon(m, d)
    d = smooth.crb(m, d)
    d = smooth.tendon_armature(m, d)
    d = smooth.factor_m(m, d)
    dc = constraint.make_constraint(m, collision_driver.collision(m, _sg(d)))
    d = d.tree_replace({f"_impl.{f}": _sg(getattr(dc._impl, f)) for f in _CONSTRAINT_FIELDS})
    return smooth.transmission(m, d)


def forward(m, d):
    """`mjx.forward`'s values; derivative with the constraint response held fixed (module docstring)."""
    d = _position(m, d)
    d = sensor.sensor_pos(m, d)
    d = fwd.fwd_velocity(m, d)
    d = sensor.sensor_vel(m, d)
    d = fwd.fwd_actuation(m, d)
    d = fwd.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        return d.replace(qacc=d.qacc_smooth)
    s = solver.solve(m, _sg(d))
    d = d.replace(
        qacc=_value_with_tangent_of(d.qacc_smooth, s.qacc), qfrc_constraint=_sg(s.qfrc_constraint)
    ).tree_replace({"_impl.efc_force": _sg(s._impl.efc_force)})
    return sensor.sensor_acc(m, d)


def step(m, d):
    """`mjx.step`'s values (JAX implementation); derivative with the constraint response held fixed."""
    d = forward(m, d)
    integrator = m.opt.integrator
    if integrator == IntegratorType.EULER:
        return fwd.euler(m, d)
    if integrator == IntegratorType.RK4:
        raise NotImplementedError("RK4 would re-enter mjx.forward; use euler or implicitfast")
    if integrator == IntegratorType.IMPLICITFAST:
        return fwd.implicit(m, d)
    raise NotImplementedError(f"integrator {integrator} not implemented")
