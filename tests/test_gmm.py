"""Gaussian mixtures against scipy and sample moments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from dtrt_jax.models import gmm


def _random_gmm(rng, k, d, covariance, batch=(5,)):
    raw = rng.normal(size=(*batch, gmm.n_raw(k, d, covariance))).astype(np.float32)
    return gmm.from_raw(jnp.asarray(raw), k, d, covariance)


def _scipy_log_prob(g, y):
    w = np.exp(np.asarray(g.log_weights, np.float64))
    out = []
    for b in range(y.shape[0]):
        dens = 0.0
        for k in range(w.shape[-1]):
            L = np.asarray(g.scale_tril[b, k], np.float64)
            dens += w[b, k] * stats.multivariate_normal(np.asarray(g.means[b, k], np.float64), L @ L.T).pdf(
                y[b]
            )
        out.append(np.log(dens))
    return np.array(out)


@pytest.mark.parametrize("covariance", ["diag", "full"])
def test_log_prob_matches_scipy(covariance):
    rng = np.random.default_rng(0)
    g = _random_gmm(rng, k=3, d=3, covariance=covariance)
    y = rng.normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_allclose(gmm.log_prob(g, jnp.asarray(y)), _scipy_log_prob(g, y), rtol=1e-4, atol=1e-4)


def test_weights_normalised_and_scales_bounded():
    rng = np.random.default_rng(1)
    raw = jnp.asarray(rng.normal(scale=50.0, size=(7, gmm.n_raw(4, 3, "full"))).astype(np.float32))
    g = gmm.from_raw(raw, 4, 3, "full", min_scale=1e-3, max_scale=10.0)
    np.testing.assert_allclose(jax.nn.logsumexp(g.log_weights, axis=-1), 0.0, atol=1e-5)
    diag = np.asarray(jnp.diagonal(g.scale_tril, axis1=-2, axis2=-1))
    assert diag.min() >= 1e-3 * (1 - 1e-5) and diag.max() <= 10.0 * (1 + 1e-5)
    assert np.all(np.triu(np.asarray(g.scale_tril), 1) == 0)
    far = jnp.full((7, 3), 1e3)
    assert np.all(np.isfinite(gmm.log_prob(g, far)))
    with pytest.raises(ValueError, match="raw outputs"):
        gmm.from_raw(raw[..., :-1], 4, 3, "full")


@pytest.mark.parametrize("covariance", ["diag", "full"])
def test_sample_moments(covariance):
    rng = np.random.default_rng(2)
    g = _random_gmm(rng, k=2, d=3, covariance=covariance, batch=())
    n = 200_000
    keys = jax.random.split(jax.random.key(0), n)
    x = np.asarray(jax.vmap(lambda k: gmm.sample(g, k))(keys), np.float64)
    w = np.exp(np.asarray(g.log_weights, np.float64))
    mu = np.asarray(g.means, np.float64)
    L = np.asarray(g.scale_tril, np.float64)
    mean = (w[:, None] * mu).sum(0)
    cov = sum(w[k] * (L[k] @ L[k].T + np.outer(mu[k], mu[k])) for k in range(2)) - np.outer(mean, mean)
    np.testing.assert_allclose(x.mean(0), mean, atol=4 * np.sqrt(np.diag(cov).max() / n))
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.03 * np.abs(cov).max())
    np.testing.assert_allclose(gmm.mean(g), mean, rtol=1e-5, atol=1e-6)


def test_heaviest_mean():
    log_w = jnp.log(jnp.array([[0.2, 0.7, 0.1], [0.5, 0.1, 0.4]]))
    means = jnp.arange(18.0).reshape(2, 3, 3)
    g = gmm.GMM(log_w, means, jnp.broadcast_to(jnp.eye(3), (2, 3, 3, 3)))
    np.testing.assert_array_equal(gmm.heaviest_mean(g), np.stack([means[0, 1], means[1, 0]]))
