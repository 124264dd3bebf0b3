"""MJX against C MuJoCo (`mujoco.mj_step`) on the UR5 model: same state, same controls, 1 s, float64; the
simulator's own step (`sim.mjx_step`) against both, and its gradient against finite differences."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from dtrt_jax import parallel
from dtrt_jax.sim import mjx_step, ur5

N_STEPS = 500  # 1 s at 500 Hz


@pytest.fixture
def x64():
    """float64 for this test only; the previous setting comes back afterwards."""
    with jax.enable_x64(True):
        yield


def _inputs():
    rng = np.random.default_rng(0)
    q0 = np.array([2.35, -1.37, 1.83, -2.03, -1.57, -2.36])
    kv_over_kp = np.array([200 / 4000] * 3 + [30 / 800] * 3)
    t = np.arange(N_STEPS) * 0.002
    batch = []
    for b in range(3):
        # a smooth joint-space trajectory with the simulator's servo feed-forward, ctrl = q_c + kv/kp dq_c,
        # kept inside the torque limits (at saturation C MuJoCo drops the clamped actuator's damping from
        # the implicit integrator's derivative and MJX does not, so saturated steps differ by design)
        amp, freq, phase = rng.uniform(0.1, 0.3, 6), rng.uniform(0.3, 0.8, 6), rng.uniform(0, 2 * np.pi, 6)
        w = 2 * np.pi * freq
        q_c = q0 + amp * np.sin(w * t[:, None] + phase)
        dq_c = amp * w * np.cos(w * t[:, None] + phase)
        ctrl = q_c + kv_over_kp * dq_c
        qpos, qvel = q_c[0] + rng.uniform(-0.002, 0.002, 6), dq_c[0]
        force = rng.uniform(-20, 20, 3)  # a human-like force on the handle
        mocap = np.array([[0.0, 0.0, -10.0], [0.5, 0.0, -10.0]])
        if b == 2:
            # a low obstacle under the handle: the episode includes arm-obstacle contact
            mocap[0] = [0.45, -0.33, 0.10 - 0.04 - 0.15]
            force = np.array([0.0, 0.0, -15.0])
            ctrl, qpos, qvel = np.broadcast_to(q0, (N_STEPS, 6)), q0, np.zeros(6)
        batch.append((qpos, qvel, ctrl, force, mocap))
    return batch


def _run_c(m, qpos, qvel, ctrl, force, mocap, handle):
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.mocap_pos[:] = qpos, qvel, mocap
    d.xfrc_applied[handle, :3] = force
    out, ncon, sat = np.zeros((N_STEPS, 6)), 0, False
    for k in range(N_STEPS):
        d.ctrl[:] = ctrl[k]
        mujoco.mj_step(m, d)
        out[k] = d.qpos
        ncon = max(ncon, d.ncon)
        sat |= bool((np.abs(d.qfrc_actuator) >= m.jnt_actfrcrange[:, 1] - 1e-9).any())
    return out, ncon, sat


def test_mjx_matches_c_mujoco_float64(x64):
    m = ur5.make_model()
    ix = ur5.ModelIndex(m)
    batch = _inputs()
    ref = [_run_c(m, *b, ix.handle_body) for b in batch]
    assert ref[2][1] > 0, "the contact episode must actually make contact"
    assert not any(r[2] for r in ref), "keep the torques below the limits (see _inputs)"

    mx = mjx.put_model(m, impl="jax")
    assert mx.opt.timestep.dtype == jnp.float64
    d0 = mjx.make_data(mx, impl="jax")

    def run(qpos, qvel, ctrl, force, mocap):
        xfrc = jnp.zeros_like(d0.xfrc_applied).at[ix.handle_body, :3].set(force)
        d = d0.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap, xfrc_applied=xfrc)

        def body(d, u):
            d_mjx = mjx.step(mx, d.replace(ctrl=u))
            d_own = mjx_step.step(mx, d.replace(ctrl=u))
            return d_mjx, (d_mjx.qpos, d_own.qpos, d_own.sensordata - d_mjx.sensordata)

        return jax.lax.scan(body, d, ctrl)[1]

    stacked = [jnp.asarray(np.stack(x)) for x in zip(*batch, strict=True)]
    got, own, dsens = (np.asarray(x) for x in jax.jit(parallel.batch_map(run))(*stacked))
    assert got.dtype == np.float64
    for b, (want, _, _) in enumerate(ref):
        if b < 2:  # the free episodes move substantially, so agreement is not trivial
            assert np.abs(want - want[0]).max() > 0.1
        np.testing.assert_allclose(got[b], want, atol=1e-4, err_msg=f"episode {b}")
    # the simulator's step: mjx.step's values from the same state (contact episode included)
    np.testing.assert_allclose(own, got, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dsens, 0.0, atol=1e-9)


@pytest.mark.slow  # 68 s of the default suite; the gradient through the loop is checked by test_sim_impedance and test_runtime
def test_own_step_gradient_matches_finite_differences_float64(x64):
    """d(final qpos)/d(handle force) through 100 steps of `mjx_step.step` (constraint rows present, none
    active: exact) by jax.grad vs central differences; mjx.step's own reverse pass is NaN on this model."""
    m = ur5.make_model()
    ix = ur5.ModelIndex(m)
    qpos, qvel, ctrl, force, mocap = _inputs()[0]
    mx = mjx.put_model(m, impl="jax")
    d0 = mjx.make_data(mx, impl="jax")

    def final(force):
        xfrc = jnp.zeros_like(d0.xfrc_applied).at[ix.handle_body, :3].set(force)
        d = d0.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap, xfrc_applied=xfrc)
        d = jax.lax.scan(lambda d, u: (mjx_step.step(mx, d.replace(ctrl=u)), None), d, ctrl[:100])[0]
        return jnp.sum(d.qpos * jnp.arange(1.0, 7.0)) + jnp.sum(d.sensordata[:3])

    g = np.asarray(jax.jit(jax.grad(final))(jnp.asarray(force)))
    f = jax.jit(final)
    h = 1e-3
    fd = np.array([(f(force + h * e) - f(force - h * e)) / (2 * h) for e in np.eye(3)])
    assert np.all(np.isfinite(g)) and np.abs(fd).max() > 1e-4
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)
