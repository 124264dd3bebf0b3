"""The uncertainty-aware role weight (`control.dcgt.uncertainty_role_weights`): its limits against the
paper's κ(‖f_h‖) in closed form, and its gradient against central finite differences (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtrt_jax import config as C
from dtrt_jax.control import dcgt

G, ALPHA, EPS, FLOOR = 1e-3, 0.3, 1e-3, 1e-8


def paper(f):
    x = ALPHA * (np.sqrt(np.sum(np.square(f)) + EPS**2) - EPS)
    return 0.5 + (0.5 - G) * np.tanh(x / 2)


@pytest.mark.parametrize("f", [np.zeros(3), np.array([3.0, -1.0, 0.5]), np.array([40.0, 0.0, 0.0])])
def test_limits(f):
    law = lambda vr, vh, beta: dcgt.uncertainty_role_weights(
        jnp.asarray(f), ALPHA, G, EPS, vr, vh, beta, FLOOR
    )  # noqa: E731
    for vr, vh, beta in (
        (1e-6, 4e-6, 0.0),
        (2e-6, 2e-6, 0.5),
        (2e-6, 2e-6, 3.0),
    ):  # β = 0 or σ_r = σ_h: the paper
        k, omk = law(vr, vh, beta)
        np.testing.assert_allclose(k, paper(f), rtol=1e-6)
        np.testing.assert_allclose(k + omk, 1.0, rtol=1e-6)
    k, _ = law(1e-2, 1e-8, 1.0)  # the robot's forecast uncertain, the human's sharp: κ -> κ_max
    np.testing.assert_allclose(k, 1 - G, rtol=1e-5)
    k, _ = law(1e-8, 1e-2, 1.0)  # the human's uncertain: at most the paper's equal share, κ = ½
    np.testing.assert_allclose(k, 0.5, rtol=1e-6)
    # in between, monotone: the robot yields more the more uncertain its forecast
    ks = [float(law(vr, 1e-6, 0.5)[0]) for vr in (1e-6, 4e-6, 1.6e-5, 6.4e-5)]
    assert all(b > a for a, b in zip(ks, ks[1:], strict=False)) and ks[0] == pytest.approx(paper(f), rel=1e-6)
    # closed form away from the cap: a_u = σ(−α‖f‖) (σ_h²/σ_r²)^β
    x = ALPHA * (np.sqrt(np.sum(np.square(f)) + EPS**2) - EPS)
    a = 1 / (1 + np.exp(x)) * ((1e-6 + FLOOR) / (1.6e-5 + FLOOR)) ** 0.5
    np.testing.assert_allclose(ks[2], 0.5 + (0.5 - G) * (1 - 2 * a), rtol=1e-6)


def test_gradient_matches_finite_differences(x64):
    f = jnp.array([3.0, -1.0, 0.5])

    def kappa(theta):
        beta, log_vr, log_vh, alpha = theta
        return dcgt.uncertainty_role_weights(f, alpha, G, EPS, jnp.exp(log_vr), jnp.exp(log_vh), beta, FLOOR)[
            0
        ]

    theta = jnp.array([0.7, np.log(3e-5), np.log(1e-6), 0.2])
    g = jax.grad(kappa)(theta)
    h = 1e-6
    fd = np.array([(kappa(theta.at[i].add(h)) - kappa(theta.at[i].add(-h))) / (2 * h) for i in range(4)])
    assert np.all(np.isfinite(g)) and np.abs(g).min() > 1e-6  # every input moves κ here
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-10)
    # where the cap binds (the human far less certain) the robot's spread no longer moves κ; still finite
    g_cap = jax.grad(kappa)(jnp.array([0.7, np.log(1e-8), np.log(1e-2), 0.2]))
    assert np.all(np.isfinite(g_cap)) and g_cap[1] == 0.0


def test_params_route_the_spread_only_when_given():
    p = dcgt.DCGTParams.from_config(C.DCGTConfig(uncertainty_gain=1.0))
    f = jnp.array([5.0, 0.0, 0.0])
    k0, _ = dcgt.params_role_weights(p, f)
    k1, _ = dcgt.params_role_weights(p, f, (jnp.float32(1e-4), jnp.float32(1e-6)))
    assert float(k1) > float(k0)
    np.testing.assert_array_equal(k0, dcgt.role_weights(f, p.alpha, p.kappa_gap, p.norm_eps)[0])
