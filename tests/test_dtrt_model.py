"""The Transformer-CVAE branch: causality, no future in prediction, latent use, the mixture head and loss
against numpy, training signal."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend.core import Literal

from dtrt_jax import config as C
from dtrt_jax.data import traj100k, windows
from dtrt_jax.models import dtrt_branches, registry, transformer_cvae
from dtrt_jax.training import evaluate

TINY = C.DTRTConfig(
    branch=C.TransformerCVAEConfig(
        d_model=16,
        d_pos=4,
        n_heads=2,
        d_ff=32,
        n_past_layers=1,
        n_future_layers=1,
        n_decoder_layers=2,
        latent_dim=4,
        n_components=2,
        kl_anneal_steps=10,
        free_bits=0.0,
    )
)


@pytest.fixture(scope="module")
def ds():
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=120, chunk=128))
    return evaluate.dataset_from_file(ts, C.WindowConfig())


@pytest.fixture(scope="module")
def model(ds):
    fns = registry.build("dtrt", TINY, ds.stats, 8, 12, ds.dt)
    w = windows.epoch_windows(ds.train, jax.random.key(0), 0, ds.cfg, ds.dt)
    w = jax.tree.map(lambda x: x[:32], w)
    params = jax.jit(fns.init)(jax.random.key(1), w)
    return fns, params, w


def _numpy_heads(raw, k):
    """Mixture parameters from the decoder's raw outputs (..., k(1 + 2·3)), in float64: log-weights, means
    and scales, the scales squashed into [1e-3, 1e2] by a sigmoid in log space (`gmm.from_raw`'s contract)."""
    raw = np.asarray(raw, np.float64)
    shifted = raw[..., :k] - raw[..., :k].max(-1, keepdims=True)
    log_w = shifted - np.log(np.sum(np.exp(shifted), -1, keepdims=True))
    means = raw[..., k : 4 * k].reshape(*raw.shape[:-1], k, 3)
    s = raw[..., 4 * k : 7 * k].reshape(*raw.shape[:-1], k, 3)
    lo, hi = np.log(1e-3), np.log(1e2)
    return log_w, means, np.exp(lo + (hi - lo) / (1.0 + np.exp(-s)))


def test_shapes_most_likely_and_loss_match_a_numpy_recomputation(ds, model):
    """Shapes, and the maths after the network redone in numpy (float64) from the decoder's raw outputs:
    most likely = the heaviest component's mean displacements × (velocity std · dt), summed over the steps;
    loss = −Σ_t log Σ_k π_k N(target_t; μ_k, diag σ_k²) (target: displacements / that scale) averaged over
    the batch, + w_kl(step)·max(KL(q ‖ p), floor), with z drawn from q with the loss's key."""
    fns, params, w = model
    cfg = TINY.branch
    K, B = cfg.n_components, 32
    ml = np.asarray(jax.jit(fns.most_likely)(params, w.history()))
    s = jax.jit(fns.sample, static_argnums=3)(params, w.history(), jax.random.key(2), 5)
    assert ml.shape == (B, 12, 3) and s.shape == (B, 5, 12, 3)
    step, key = 7, jax.random.key(3)
    loss, m = jax.jit(fns.loss)(params, w, key, step)
    assert set(m) >= {"nll", "kl", "loss"}

    module = transformer_cvae.TransformerCVAE(cfg, 8, 12)
    apply = jax.jit(module.apply, static_argnames="method")
    st = ds.stats
    feats = np.concatenate([w.past_pos, w.past_vel, w.past_acc, w.past_extra], -1)
    x = jnp.asarray(((feats - st.in_mean) / st.in_std).astype(np.float32))
    memory, (mu_p, lv_p) = apply(params, x, method=module.encode_past)
    scale = np.asarray(st.in_std, np.float64)[3:6] * ds.dt  # one step's displacement, m

    log_w, means, _ = _numpy_heads(apply(params, mu_p, x, memory, method=module.decode), K)
    heaviest = np.take_along_axis(means, log_w.argmax(-1)[..., None, None], axis=-2)[..., 0, :]
    assert np.mean(log_w.argmax(-1) == 1) > 0.05  # the heaviest component is not always the first
    terms = heaviest * scale
    # float32 sums of 12 terms: a few ulp of the sum of their magnitudes
    np.testing.assert_allclose(ml, np.cumsum(terms, 1), rtol=0, atol=32 * 6e-8 * np.abs(terms).sum(1).max())

    vel_std = np.asarray(st.in_std)[3:6]
    y = np.concatenate([w.fut_pos, w.fut_vel], -1) / np.concatenate([st.fut_std, vel_std])
    mu_q, lv_q = apply(params, jnp.asarray(y, jnp.float32), memory, method=module.encode_future)
    z = mu_q + jnp.exp(0.5 * lv_q) * jax.random.normal(key, mu_q.shape, mu_q.dtype)
    log_w, means, sig = _numpy_heads(apply(params, z, x, memory, method=module.decode), K)
    fut = np.asarray(w.fut_pos, np.float64)
    target = np.diff(np.concatenate([np.zeros_like(fut[:, :1]), fut], 1), axis=1) / scale
    r = (target[..., None, :] - means) / sig  # (B, T, K, 3)
    log_n = -0.5 * np.sum(r**2, -1) - np.sum(np.log(sig), -1) - 1.5 * np.log(2 * np.pi)
    a = log_w + log_n
    log_p = a.max(-1) + np.log(np.sum(np.exp(a - a.max(-1, keepdims=True)), -1))  # (B, T)
    nll = -np.mean(np.sum(log_p, 1))
    mq, lq, mp, lp = (np.asarray(v, np.float64) for v in (mu_q, lv_q, mu_p, lv_p))
    kl = np.mean(0.5 * np.sum(lp - lq + (np.exp(lq) + (mq - mp) ** 2) / np.exp(lp) - 1.0, -1))
    w_kl = cfg.w_kl * min(1.0, step / cfg.kl_anneal_steps)
    assert w_kl > 0
    # float32 rounding over B·T per-step log-densities, each a few tens of operations
    tol = 64 * 6e-8 * np.mean(np.sum(np.abs(log_p), 1))
    np.testing.assert_allclose(m["nll"], nll, rtol=0, atol=tol)
    np.testing.assert_allclose(m["kl"], kl, rtol=1e-5)
    np.testing.assert_allclose(loss, cfg.w_nll * nll + w_kl * max(kl, cfg.free_bits), rtol=0, atol=2 * tol)


def test_decoder_is_causal(ds, model):
    """Perturbing decoder query k changes no output at steps < k, and does change step k."""
    fns, params, w = model
    module = transformer_cvae.TransformerCVAE(TINY.branch, 8, 12)
    from dtrt_jax.models import base

    apply = jax.jit(module.apply, static_argnames="method")  # one program per method, every query the same
    x = base.standardised_features(w.history(), ds.stats)[:4]
    memory, (mu, _) = apply(params, x, method=module.encode_past)
    q = apply(params, mu, x, method=module.decoder_queries)
    out = apply(params, q, memory, method=module.decode_tokens)
    for k in (0, 5, 11):
        q2 = q.at[:, k].add(jax.random.normal(jax.random.key(k), q[:, k].shape))
        out2 = apply(params, q2, memory, method=module.decode_tokens)
        np.testing.assert_array_equal(out2[:, :k], out[:, :k])
        assert np.abs(np.asarray(out2[:, k] - out[:, k])).max() > 1e-4


def _future_encoder_leaves(params):
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    is_future = [
        any(getattr(p, "key", "").startswith(("future_", "posterior_")) for p in path) for path, _ in flat
    ]
    return flat, is_future


def test_prediction_never_evaluates_the_future_encoder(model):
    """At the jaxpr level: the future encoder's parameters feed no equation of most_likely or sample."""
    fns, params, w = model
    flat, is_future = _future_encoder_leaves(params)
    assert sum(is_future) >= 10
    leaves = [leaf for _, leaf in flat]
    treedef = jax.tree.structure(params)
    h = w.history()
    for fn in (lambda p: fns.most_likely(p, h), lambda p: fns.sample(p, h, jax.random.key(0), 3)):
        jaxpr = jax.make_jaxpr(lambda *ls, fn=fn: fn(jax.tree.unflatten(treedef, ls)))(*leaves)
        used = _used_vars(jaxpr.jaxpr)
        for var, fut in zip(jaxpr.jaxpr.invars, is_future, strict=True):
            if fut:
                assert var not in used
        assert any(var in used for var, fut in zip(jaxpr.jaxpr.invars, is_future, strict=True) if not fut)
    # And numerically: NaN future-encoder parameters leave predictions unchanged.
    nan_params = jax.tree.unflatten(
        treedef, [jnp.full_like(x, jnp.nan) if f else x for x, f in zip(leaves, is_future, strict=True)]
    )
    most_likely = jax.jit(fns.most_likely)
    np.testing.assert_array_equal(most_likely(nan_params, h), most_likely(params, h))
    # ...whereas the training loss does read them.
    assert not np.isfinite(jax.jit(fns.loss)(nan_params, w, jax.random.key(0), 0)[0])


def _used_vars(jaxpr):
    used = set()
    for eqn in jaxpr.eqns:
        used.update(v for v in eqn.invars if not isinstance(v, Literal))
    used.update(v for v in jaxpr.outvars if not isinstance(v, Literal))
    return used


def test_prediction_ignores_future_fields(model):
    """most_likely takes a History: there are no future fields to read at all."""
    fns, params, w = model
    h = w.history()
    assert not hasattr(h, "fut_pos")
    w2 = w._replace(fut_pos=w.fut_pos + 1.0, fut_vel=w.fut_vel * 3)
    most_likely = jax.jit(fns.most_likely)
    np.testing.assert_array_equal(most_likely(params, w2.history()), most_likely(params, h))


def test_samples_differ_with_z(ds, model):
    fns, params, w = model
    s = jax.jit(fns.sample, static_argnums=3)(params, w.history(), jax.random.key(5), 8)
    assert np.asarray(s.std(axis=1)).mean() > 0
    # Different Z with the mixture mode (no GMM noise): the decoder really depends on Z.
    from dtrt_jax.models import base, gmm

    module = transformer_cvae.TransformerCVAE(TINY.branch, 8, 12)
    apply = jax.jit(module.apply, static_argnames="method")
    x = base.standardised_features(w.history(), ds.stats)
    memory, (mu, _) = apply(params, x, method=module.encode_past)
    outs = [
        gmm.heaviest_mean(gmm.from_raw(apply(params, mu + d, x, memory, method=module.decode), 2, 3, "diag"))
        for d in (0.0, 2.0)
    ]
    assert np.abs(np.asarray(outs[0] - outs[1])).max() > 1e-3


def test_loss_gradients_finite_and_kl_annealed(model):
    fns, params, w = model
    g = jax.jit(jax.grad(lambda p: fns.loss(p, w, jax.random.key(0), 5)[0]))(params)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(g))
    loss = jax.jit(fns.loss)  # the step is traced: one program for both
    _, m0 = loss(params, w, jax.random.key(0), 0)
    _, m1 = loss(params, w, jax.random.key(0), 1000)
    assert float(m0["w_kl"]) == 0.0 and float(m1["w_kl"]) == TINY.branch.w_kl


def test_free_bits_floor(ds, model):
    """loss = w_nll·nll + w_kl·max(kl, floor): a floor above the KL replaces it by the constant floor."""
    _, params, w = model
    for floor in (0.0, 1e6):
        cfg = dataclasses.replace(TINY, branch=dataclasses.replace(TINY.branch, free_bits=floor))
        fns = registry.build("dtrt", cfg, ds.stats, 8, 12, ds.dt)
        loss, m = jax.jit(fns.loss)(params, w, jax.random.key(0), 10_000)
        np.testing.assert_allclose(loss, m["nll"] + cfg.branch.w_kl * max(float(m["kl"]), floor), rtol=1e-6)
    kl = transformer_cvae.kl_diag_gaussians
    mu = jnp.ones((2, 4))
    np.testing.assert_allclose(kl(mu, jnp.zeros((2, 4)), mu, jnp.zeros((2, 4))), 0.0, atol=1e-6)
    # KL(N(0, 1) || N(1, 1)) = 1/2 per dimension; KL(N(0, e) || N(0, 1)) = (e - 1 - 1)/2.
    np.testing.assert_allclose(kl(jnp.zeros(3), jnp.zeros(3), jnp.ones(3), jnp.zeros(3)), 1.5, rtol=1e-6)
    np.testing.assert_allclose(
        kl(jnp.zeros(1), jnp.ones(1), jnp.zeros(1), jnp.zeros(1)), (np.e - 2) / 2, rtol=1e-6
    )


def test_robot_branch_ignores_force_and_human_branch_needs_it(ds):
    stats = ds.stats._replace(
        in_mean=np.concatenate([ds.stats.in_mean, np.zeros(3, np.float32)]),
        in_std=np.concatenate([ds.stats.in_std, np.ones(3, np.float32)]),
    )
    robot = dtrt_branches.make_model(TINY, stats, 8, 12, ds.dt)
    w = jax.tree.map(lambda x: x[:4], ds.test)
    w = w._replace(past_extra=jnp.ones((4, 8, 3)))
    p = jax.jit(robot.init)(jax.random.key(0), w)
    w2 = w._replace(past_extra=-5 * jnp.ones((4, 8, 3)))
    robot_ml = jax.jit(robot.most_likely)
    np.testing.assert_array_equal(robot_ml(p, w.history()), robot_ml(p, w2.history()))
    human = dtrt_branches.make_model(dataclasses.replace(TINY, role="human"), stats, 8, 12, ds.dt)
    ph = jax.jit(human.init)(jax.random.key(0), w)
    human_ml = jax.jit(human.most_likely)
    assert np.abs(np.asarray(human_ml(ph, w.history()) - human_ml(ph, w2.history()))).max() > 0
    with pytest.raises(ValueError, match="needs force channels"):
        dtrt_branches.make_model(dataclasses.replace(TINY, role="human"), ds.stats, 8, 12, ds.dt)
    with pytest.raises(ValueError, match="role"):
        dtrt_branches.make_model(dataclasses.replace(TINY, role="arm"), ds.stats, 8, 12, ds.dt)


def test_bfloat16_predictions_are_a_named_option_close_to_float32(ds, model):
    """``compute_dtype="bfloat16"`` runs the network's products in bfloat16 (the jaxpr's dot_generals) and
    returns float32 positions close to float32's; float32 stays the default; other names are refused."""
    fns, params, w = model
    half = registry.build("dtrt", TINY, ds.stats, 8, 12, ds.dt, compute_dtype="bfloat16")
    h = w.history()

    def dot_dtypes(f):  # the result dtype of every dot_general in the prediction's jaxpr (nested ones too)
        text = str(jax.make_jaxpr(f.most_likely)(params, h))
        return {ln.split(":", 1)[1].split("[", 1)[0] for ln in text.splitlines() if "= dot_general" in ln}

    # (jax.nn.dot_product_attention takes its logits in float32 whatever the inputs: those stay f32)
    assert dot_dtypes(fns) == {"f32"} and "bf16" in dot_dtypes(half), (dot_dtypes(fns), dot_dtypes(half))
    full, low = np.asarray(jax.jit(fns.most_likely)(params, h)), jax.jit(half.most_likely)(params, h)
    assert low.dtype == jnp.float32
    motion = np.abs(full).max()  # positions relative to the last observed point
    err = np.abs(np.asarray(low) - full).max()
    assert 0.0 < err <= 0.05 * motion, (err, motion)
    with pytest.raises(ValueError, match="compute_dtype"):
        registry.build("dtrt", TINY, ds.stats, 8, 12, ds.dt, compute_dtype="float16")
    with pytest.raises(ValueError, match="dtrt only"):
        registry.build("rt", C.RTConfig(), ds.stats, 8, 12, ds.dt, compute_dtype="bfloat16")


def test_load_predictor_offers_bfloat16_and_refuses_other_names(tmp_path):
    """The shipped DTRT checkpoint through the public API in bfloat16: float32 positions within 2 mm of the
    float32 predictor's on one history (Table I's bound is checked by experiments/bf16_table1_check.py)."""
    import dtrt_jax

    h = np.cumsum(np.full((10, 3), 0.01), axis=0)
    full = dtrt_jax.load_predictor("checkpoints/dtrt_traj100k", rate_hz=10).most_likely(h)
    half = dtrt_jax.load_predictor(
        "checkpoints/dtrt_traj100k", rate_hz=10, compute_dtype="bfloat16"
    ).most_likely(h)
    assert half.dtype == np.float32 and 0.0 < np.abs(half - full).max() < 2e-3
    with pytest.raises(ValueError, match="compute_dtype must be one of"):
        dtrt_jax.load_predictor("checkpoints/dtrt_traj100k", compute_dtype="fp8")
