"""The shipped DTRT checkpoint: it loads, uses its latent, and beats the linear reference on fresh data."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dtrt_jax import config as C
from dtrt_jax import load_predictor
from dtrt_jax.data import traj100k, windows
from dtrt_jax.models import base, gmm, transformer_cvae
from dtrt_jax.training import evaluate, predictor

CKPT = Path(__file__).resolve().parent.parent / "checkpoints" / "dtrt_traj100k"


@pytest.fixture(scope="module")
def fresh():
    """A small set from a seed the checkpoint never saw (it was trained on seed 0)."""
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=800, seed=777, chunk=1024))
    return ts, evaluate.dataset_from_file(ts, C.WindowConfig())


@pytest.fixture(scope="module")
def shipped():
    fns, params, meta = predictor.load_params(CKPT)
    return fns, params, meta


def test_loads_with_its_rate(shipped):
    _, _, meta = shipped
    pred = load_predictor(CKPT, rate_hz=10)
    assert pred.t_obs == 8 and pred.t_fut == 12 and pred.probabilistic
    assert meta["model"] == "dtrt" and meta["rate_hz"] == 10
    out = pred.most_likely(np.cumsum(np.full((10, 3), 0.01, np.float32), axis=0))
    assert out.shape == (12, 3) and np.isfinite(out).all()


def _branch(meta):
    cfg = C.from_dict(C.DTRTConfig, meta["model_config"]).branch
    return cfg, transformer_cvae.TransformerCVAE(cfg, 8, 12)


def test_latent_is_used(shipped, fresh):
    """KL(q(Z|X,Y) || p(Z|X)) on fresh windows stays above the free-bits floor, and the decoded futures
    move with Z (the mixture means differ by millimetres between Z = mean and Z = mean ± 2σ)."""
    _, params, meta = shipped
    _, ds = fresh
    cfg, module = _branch(meta)
    stats = windows.stats_from_json(meta["stats"])
    w = ds.test
    x = base.standardised_features(w.history(), stats)
    vel_std = np.asarray(stats.in_std)[3:6]
    fut_scale = jnp.asarray(np.concatenate([stats.fut_std, vel_std]))
    y = jnp.concatenate([w.fut_pos, w.fut_vel], axis=-1) / fut_scale

    @jax.jit
    def run(params):
        memory, (mu_p, lv_p) = module.apply(params, x, method=module.encode_past)
        mu_q, lv_q = module.apply(params, y, memory, method=module.encode_future)
        kl = transformer_cvae.kl_diag_gaussians(mu_q, lv_q, mu_p, lv_p)
        means = [
            gmm.heaviest_mean(
                gmm.from_raw(
                    module.apply(params, mu_p + d * jnp.exp(0.5 * lv_p), x, memory, method=module.decode),
                    cfg.n_components,
                    3,
                    cfg.covariance,
                )
            )
            for d in (0.0, 2.0, -2.0)
        ]
        scale = jnp.asarray(vel_std * float(meta["dt"]))
        pos = [jnp.cumsum(m * scale, axis=-2) for m in means]
        return kl, pos

    kl, pos = run(params)
    assert float(kl.mean()) > cfg.free_bits
    shift = np.linalg.norm(np.asarray(pos[1] - pos[2])[:, -1], axis=-1)  # final-point spread, m
    assert np.median(shift) > 1e-3


def test_beats_linear_least_squares_on_fresh_data(shipped, fresh):
    fns, params, _ = shipped
    _, ds = fresh
    ref = evaluate.reference_errors(ds)["linear_least_squares"]
    r = evaluate.prediction_errors(evaluate.make_prediction_eval(fns, 20), params, ds.test, jax.random.key(0))
    assert r["ml_ade_mm"] < 0.95 * ref["ade_mm"] and r["ml_fde_mm"] < 0.95 * ref["fde_mm"]
    assert r["min_ade_mm"] <= 0.75 * r["ml_ade_mm"]


BASELINES = [
    d
    for d in sorted(CKPT.parent.glob("*_traj100k"))
    if d.name != "dtrt_traj100k" and (d / "meta.json").exists()
]


@pytest.mark.parametrize("directory", BASELINES, ids=[d.name for d in BASELINES])
def test_shipped_baselines_load_at_their_rate_and_beat_linear_least_squares(directory, fresh):
    """Each shipped Table I baseline (checkpoints/<model>_traj100k) loads through `load_predictor` at 10 Hz
    and, on a set it never saw, beats the 8 -> 12 linear least-squares predictor in ML ADE and FDE."""
    fns, params, meta = predictor.load_params(directory)
    assert f"{meta['model']}_traj100k" == directory.name and meta["rate_hz"] == 10
    out = load_predictor(directory, rate_hz=10).most_likely(
        np.cumsum(np.full((10, 3), 0.01, np.float32), axis=0)
    )
    assert out.shape == (12, 3) and np.isfinite(out).all()
    _, ds = fresh
    ref = evaluate.reference_errors(ds)["linear_least_squares"]
    r = evaluate.prediction_errors(evaluate.make_prediction_eval(fns, 20), params, ds.test, jax.random.key(0))
    assert r["ml_ade_mm"] < 0.95 * ref["ade_mm"] and r["ml_fde_mm"] < 0.95 * ref["fde_mm"]
