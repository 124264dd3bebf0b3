"""The baselines (Robot Trajectron, LSTM+FC, Trajectory Transformer): shapes, causal use of the history,
RT's parameter count and Gaussian, the evaluation definitions, the optimisers, and training through the
shared pipeline (train -> checkpoint -> evaluate, library and CLI)."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.stats

from dtrt_jax import cli
from dtrt_jax import config as C
from dtrt_jax.data import traj100k, windows
from dtrt_jax.models import base, registry
from dtrt_jax.models.baselines import rt, traj_transformer
from dtrt_jax.training import checkpoint, evaluate, predictor, state, train

TINY = {
    "rt": C.RTConfig(
        history_dim=8,
        future_dim=8,
        n_classes=4,
        prior_hidden=8,
        decoder_dim=16,
        kl_crossover=8,
        z_logit_clip_crossover=8,
    ),
    "lstm_fc": C.LSTMFCConfig(hidden=16, n_layers=2, fc_per_output=4),
    "traj_transformer": C.TrajTransformerConfig(
        d_model=16, n_heads=2, d_ff=32, n_encoder_layers=1, n_decoder_layers=2, dropout=0.1
    ),
}
NAMES = tuple(TINY)
# 212 training sequences -> 6 steps an epoch: calls of 2 steps keep one compiled train call per model.
TC = C.TrainConfig(batch_size=32, epochs=2, steps_per_call=2, eval_every=1000, warmup_steps=4, eval_samples=3)


@pytest.fixture(scope="module")
def ds():
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=120, chunk=128))
    return ts, evaluate.dataset_from_file(ts, C.WindowConfig())


@pytest.fixture(scope="module")
def models(ds):
    """name -> (ModelFns, params, 16 training windows); shared by the shape and causality tests."""
    _, d = ds
    w = windows.epoch_windows(d.train, jax.random.key(0), 0, d.cfg, d.dt)
    w = jax.tree.map(lambda x: x[:16], w)
    out = {}
    for name in NAMES:
        fns = registry.build(name, TINY[name], d.stats, 8, 12, d.dt)
        out[name] = (fns, jax.jit(fns.init)(jax.random.key(1), w), w)
    return out


_ml = {name: None for name in NAMES}


_samplers = {}


def _sample(name, fns):
    # One compiled sampler per model (n is static), shared by the tests.
    if name not in _samplers:
        _samplers[name] = jax.jit(fns.sample, static_argnums=3)
    return _samplers[name]


def _most_likely(name, fns):
    # One compiled function per model, shared by the tests.
    if _ml[name] is None:
        _ml[name] = jax.jit(fns.most_likely)
    return _ml[name]


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_loss(models, name):
    fns, params, w = models[name]
    ml = _most_likely(name, fns)(params, w.history())
    assert ml.shape == (16, 12, 3) and np.all(np.isfinite(ml))
    loss, m = jax.jit(fns.loss)(params, w, jax.random.key(2), 0)
    assert np.isfinite(loss) and "loss" in m and np.isclose(m["loss"], loss)
    if name == "rt":
        assert fns.probabilistic
        s = _sample(name, fns)(params, w.history(), jax.random.key(3), 5)
        assert s.shape == (16, 5, 12, 3) and np.all(np.isfinite(s))
        assert set(m) >= {"nll", "kl", "mutual_info_p", "mse", "w_kl"}
    else:
        assert fns.sample is None and not fns.probabilistic


@pytest.mark.parametrize("name", NAMES)
def test_predictions_read_only_the_history(models, name):
    """Given whole windows, a prediction is unchanged when the future is replaced, and changes with the past."""
    fns, params, w = models[name]
    ml = _most_likely(name, fns)
    k1, k2 = jax.random.split(jax.random.key(4))
    other_future = w._replace(
        fut_pos=jax.random.normal(k1, w.fut_pos.shape), fut_vel=jax.random.normal(k2, w.fut_vel.shape)
    )
    np.testing.assert_array_equal(ml(params, w), ml(params, other_future))
    other_past = w._replace(past_vel=w.past_vel * 1.5 + 0.05)
    assert np.max(np.abs(ml(params, w) - ml(params, other_past))) > 1e-6
    if fns.sample is not None:
        key = jax.random.key(5)
        sample = _sample(name, fns)
        np.testing.assert_array_equal(sample(params, w, key, 3), sample(params, other_future, key, 3))


def test_traj_transformer_decoder_is_causal(models):
    """Changing decoder input j never changes outputs < j (and does change output j)."""
    fns, params, w = models["traj_transformer"]
    cfg = TINY["traj_transformer"]
    module = traj_transformer.TrajTransformer(cfg, 12)
    u = w.past_vel / 0.1
    memory = module.apply(params, u, method=traj_transformer.TrajTransformer.encode)
    dec_in = jax.random.normal(jax.random.key(6), (16, 12, 4))
    decode = jax.jit(
        lambda d: module.apply(params, d, memory, method=traj_transformer.TrajTransformer.decode)
    )
    base_out = decode(dec_in)
    for j in (1, 5, 11):
        out = decode(dec_in.at[:, j].add(3.0))
        np.testing.assert_allclose(out[:, :j], base_out[:, :j], atol=1e-6)
        assert np.max(np.abs(out[:, j] - base_out[:, j])) > 1e-4


def test_traj_transformer_greedy_matches_masked_fixed_length_decoding(models, ds):
    """Greedy decoding (growing decoder input, as the original) equals decoding a fixed-length buffer under
    the causal mask, filled one output at a time: the mask makes the unfilled tail invisible."""
    _, d = ds
    _, params, w = models["traj_transformer"]
    T = 4  # a shorter horizon (the parameters do not depend on it): fewer shapes to compile
    cfg = TINY["traj_transformer"]
    fns = registry.build("traj_transformer", cfg, d.stats, 8, T, d.dt)
    module = traj_transformer.TrajTransformer(cfg, T)
    v_mean, v_std = d.stats.in_mean[3:6], d.stats.in_std[3:6]
    u = (w.past_vel - v_mean) / v_std
    memory = module.apply(params, u, method=traj_transformer.TrajTransformer.encode)
    decode = jax.jit(
        lambda dec: module.apply(params, dec, memory, method=traj_transformer.TrajTransformer.decode)
    )
    buf = jnp.zeros((16, T, 4)).at[:, :1].set(traj_transformer.start_token(16))
    outs = []
    for t in range(T):
        outs.append(decode(buf)[:, t])
        if t + 1 < T:
            buf = buf.at[:, t + 1].set(outs[-1])
    ref = np.cumsum((np.asarray(jnp.stack(outs, 1)[..., :3]) * v_std + v_mean) * d.dt, axis=1)
    np.testing.assert_allclose(jax.jit(fns.most_likely)(params, w.history()), ref, atol=1e-5)


def _rt_pytorch_parameter_count(c: C.RTConfig) -> int:
    """RT's released architecture counted layer by layer in PyTorch's layout (two biases per gate)."""
    lstm = lambda i, h: 4 * h * (i + h) + 8 * h  # noqa: E731
    lin = lambda i, o: i * o + o  # noqa: E731
    K, Hx, Hy, Hd = c.n_classes, c.history_dim, c.future_dim, c.decoder_dim
    return (
        lstm(9, Hx)  # history encoder
        + 2 * lstm(3, Hy)  # bidirectional future encoder
        + 2 * lin(9, Hy)  # its initial h, c
        + lin(Hx, c.prior_hidden)
        + lin(c.prior_hidden, K)  # p(z|x)
        + lin(Hx + 4 * Hy, K)  # q(z|x,y)
        + lin(9, 3)  # initial action
        + 3 * Hd * (K + Hx + 3 + Hd)
        + 6 * Hd  # GRU cell
        + lin(K + Hx, Hd)  # GRU initial state
        + lin(Hd, 1)  # per-step log-weight of the single-component GMM (inert; not ported)
        + 3 * lin(Hd, 3)  # mean, log sigma, correlations
    )


def test_rt_parameter_count():
    cfg = C.RTConfig()
    fns = registry.build("rt", cfg, None, 8, 12, 0.1)
    params = jax.eval_shape(fns.init, jax.random.key(0), predictor.dummy_history(8, 0))  # shapes only
    n = sum(np.size(x) for x in jax.tree.leaves(params))
    released = _rt_pytorch_parameter_count(cfg)
    assert released == 103_226  # the count of the released model
    assert n == released - (cfg.decoder_dim + 1)  # all but the inert log-weight projection
    assert abs(n / 103_226 - 1) < 0.05


def test_rt_gaussian_log_det_against_scipy():
    """log N with RT's full-covariance parametrisation equals scipy's; the released det-Σ formula does not."""
    rng = np.random.default_rng(0)
    log_sigma = rng.normal(0.0, 0.8, (64, 3)).astype(np.float32)
    corr = rng.uniform(-0.6, 0.6, (64, 3)).astype(np.float32)
    mu = rng.normal(0, 1, (64, 3)).astype(np.float32)
    v = (mu + rng.normal(0, 1.5, (64, 3))).astype(np.float32)
    chol = rt.cholesky_factor(jnp.asarray(log_sigma), jnp.asarray(corr))
    ours = np.asarray(rt.gaussian_log_prob(jnp.asarray(v), jnp.asarray(mu), chol))
    L = np.asarray(chol.matrix(), np.float64)
    cov = L @ np.swapaxes(L, -1, -2)
    ref = np.array([scipy.stats.multivariate_normal(mu[i], cov[i]).logpdf(v[i]) for i in range(64)])
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-4)
    # L is the Cholesky factor of diag(σ) R diag(σ) (R positive definite here, so no clamp is active).
    s = np.exp(log_sigma.astype(np.float64))
    for i in range(8):
        r01, r02, r12 = corr[i]
        R = np.array([[1, r01, r02], [r01, 1, r12], [r02, r12, 1]], np.float64)
        np.testing.assert_allclose(cov[i], np.diag(s[i]) @ R @ np.diag(s[i]), rtol=1e-4, atol=1e-6)
    # The released code's -1/2 det(Sigma) in place of -1/2 log det(Sigma) is not the log-density.
    maha = np.einsum("bi,bij,bj->b", v - mu, np.linalg.inv(cov), v - mu)
    released = -1.5 * math.log(2 * math.pi) - 0.5 * np.linalg.det(cov) - 0.5 * maha
    assert np.max(np.abs(released - ref)) > 1.0


def test_rt_most_likely_is_the_argmax_class_mean(models, ds):
    _, d = ds
    fns, params, w = models["rt"]
    cfg = TINY["rt"]
    means = rt.make_class_means(cfg, d.stats, 8, 12, d.dt)(params, w.history())
    prior = rt.make_prior(cfg, 12)(params, w.history())
    assert means.shape == (16, cfg.n_classes, 12, 3)
    np.testing.assert_allclose(prior.sum(-1), 1.0, rtol=1e-5)
    best = np.argmax(np.asarray(prior), axis=-1)
    ml = _most_likely("rt", fns)(params, w.history())
    np.testing.assert_allclose(ml, np.asarray(means)[np.arange(16), best], atol=1e-6)
    # Samples are draws around the class means, not copies of them.
    s = _sample("rt", fns)(params, w.history(), jax.random.key(7), 8)
    assert np.std(np.asarray(s), axis=1).mean() > 0


def _np_rt_decode(p, x, state, classes, noise, K):
    """Reference decoder in float64 numpy, written from RT's equations with the one-hot z concatenated:
    h_0 = Linear([z, x]), GRU input [z, x, a_{t-1}], a_0 = Linear(X_last), a_t = μ_t + L_t ε_t."""
    f = lambda a: np.asarray(a, np.float64)  # noqa: E731
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))  # noqa: E731
    g = p["gru"]
    w_ih, w_hh, b_ih, b_hh = f(g["w_ih"]), f(g["w_hh"]), f(g["b_ih"]), f(g["b_hh"])
    lin = lambda name, v: v @ f(p[name]["kernel"]) + f(p[name]["bias"])  # noqa: E731
    B, R = classes.shape
    H = w_hh.shape[0]
    out = np.zeros(noise.shape if noise is not None else (B, R, 12, 3))
    for b in range(B):
        for r in range(R):
            zx = np.concatenate([np.eye(K)[classes[b, r]], f(x[b])])
            h = lin("decoder_h0", zx)
            a = lin("initial_action", f(state[b]))
            for t in range(out.shape[2]):
                gi = np.concatenate([zx, a]) @ w_ih + b_ih
                gh = h @ w_hh + b_hh
                rr, u = sig(gi[:H] + gh[:H]), sig(gi[H : 2 * H] + gh[H : 2 * H])
                n = np.tanh(gi[2 * H :] + rr * gh[2 * H :])
                h = (1 - u) * n + u * h
                mu = lin("gauss_mu", h)
                if noise is None:
                    a = mu
                else:
                    L = np.asarray(
                        rt.cholesky_factor(
                            jnp.asarray(lin("gauss_log_sigma", h)), jnp.tanh(lin("gauss_corr", h))
                        ).matrix(),
                        np.float64,
                    )
                    a = mu + L @ noise[b, r, t]
                out[b, r, t] = a
    return out


def test_rt_decoder_matches_a_one_hot_reference(models):
    """The decoder's shared [z, x] projection (a row gather for z, x projected once per window) gives the
    actions of the plain one-hot concatenation, for the class enumeration and for given classes."""
    fns, params, w = models["rt"]
    cfg = TINY["rt"]
    module = rt.RobotTrajectron(cfg, 12)
    x_st = rt._state(w.history(), cfg)[:3]
    x = module.apply(params, x_st, method=rt.RobotTrajectron.encode_history)
    state = x_st[:, -1]
    K = cfg.n_classes
    enum = np.broadcast_to(np.arange(K), (3, K))
    _, _, a_enum = module.apply(params, x, state, None, method=rt.RobotTrajectron.decode)
    ref = _np_rt_decode(params["params"], x, state, enum, None, K)
    np.testing.assert_allclose(np.asarray(a_enum), ref, rtol=1e-4, atol=1e-5)
    classes = np.array([[2, 0], [3, 3], [1, 2]])
    noise = np.random.default_rng(3).normal(size=(3, 2, 12, 3))
    _, _, a = module.apply(
        params,
        x,
        state,
        jnp.asarray(noise, jnp.float32),
        jnp.asarray(classes),
        method=rt.RobotTrajectron.decode,
    )
    ref = _np_rt_decode(params["params"], x, state, classes, noise, K)
    np.testing.assert_allclose(np.asarray(a), ref, rtol=1e-4, atol=1e-4)


def test_ml_and_best_of_n_definitions_hand_built():
    """ML error, best-of-N (min ADE and min FDE taken independently) and an extra candidate set, on windows
    whose errors are known by hand; the batch padding of prediction_errors must not count twice."""
    T, n = 3, 5
    gt = np.zeros((n, T, 3), np.float32)
    along_x = lambda errs: np.stack([np.array(errs, np.float32), np.zeros(T), np.zeros(T)], -1)  # noqa: E731
    a, b, c = along_x([0, 0, 3]), along_x([2, 2, 0]), along_x([5, 5, 5])  # ADE 1, 4/3, 5; FDE 3, 0, 5
    cand = jnp.asarray(np.stack([a, b, c])[None].repeat(n, 0))  # (n, 3, T, 3)
    fake = base.ModelFns(
        init=None,
        loss=None,
        most_likely=lambda p, h: jnp.broadcast_to(jnp.asarray(c), (h.past_pos.shape[0], T, 3)),
        sample=lambda p, h, key, k: cand[: h.past_pos.shape[0], :k],
    )
    z = jnp.zeros((n, 4, 3))
    w = windows.Windows(z, z, z, jnp.asarray(gt), jnp.asarray(gt), z[:, 0], jnp.zeros((n, 4, 0)))
    extras = {"pairs": lambda p, h: cand[: h.past_pos.shape[0], 1:]}  # candidates b, c only
    f = evaluate.make_prediction_eval(fake, n_samples=3, extras=extras)
    m = evaluate.prediction_errors(f, None, w, jax.random.key(0), batch_size=2)
    assert m["n_windows"] == n
    np.testing.assert_allclose([m["ml_ade_mm"], m["ml_fde_mm"]], [5000, 5000], rtol=1e-6)
    np.testing.assert_allclose([m["min_ade_mm"], m["min_fde_mm"]], [1000, 0], atol=1e-3)
    np.testing.assert_allclose([m["pairs_ade_mm"], m["pairs_fde_mm"]], [4000 / 3, 0], rtol=1e-5, atol=1e-3)
    # Best-of-2 sees only a and b: the same minima; best-of-1 sees a only.
    m1 = evaluate.prediction_errors(evaluate.make_prediction_eval(fake, 1), None, w, jax.random.key(0))
    np.testing.assert_allclose([m1["min_ade_mm"], m1["min_fde_mm"]], [1000, 3000], rtol=1e-6)


def _updates(tx, n_steps):
    """Per-step updates of optimiser ``tx`` on one parameter under a constant gradient (Adam: ≈ -lr_t)."""
    params = jnp.zeros(())
    opt = tx.init(params)
    out = []
    for _ in range(n_steps):
        u, opt = tx.update(jnp.asarray(0.5), opt, params)
        out.append(float(u))
    return np.array(out)


def test_optimizers_follow_their_published_schedules():
    assert registry.resolve_train_config("rt", C.TrainConfig()).optimizer == "adam_exp"
    assert registry.resolve_train_config("lstm_fc", C.TrainConfig()).optimizer == "adam_geometric"
    for name in ("dtrt", "traj_transformer"):
        assert registry.resolve_train_config(name, C.TrainConfig()).optimizer == "adamw_cosine"
    assert state.resolve_optimizer(C.TrainConfig()) == "adamw_cosine"  # no model: DTRT's, unchanged
    with pytest.raises(ValueError, match="TrainConfig.optimizer"):
        state.make_optimizer(C.TrainConfig(optimizer="sgd"), 10)
    # adam_exp: lr * 0.999^t (a constant gradient makes Adam's step exactly the learning rate).
    cfg = C.TrainConfig(lr=1e-2, lr_decay=0.999)
    u = _updates(state.make_optimizer(cfg, 100, model="rt"), 30)
    np.testing.assert_allclose(-u, 1e-2 * 0.999 ** np.arange(30), rtol=1e-4)
    # adam_geometric: 10 epochs of 3 steps, factor 0.05^(e / 5) over the first 6 epochs, then held.
    cfg = C.TrainConfig(lr=1e-2, epochs=10, decay_final=0.05, decay_fraction=0.6)
    u = _updates(state.make_optimizer(cfg, 30, model="lstm_fc"), 30)
    epoch = np.arange(30) // 3
    np.testing.assert_allclose(-u, 1e-2 * 0.05 ** np.minimum(epoch / 5, 1.0), rtol=1e-4)
    # adam_exp clips each gradient element to ±clip_value before Adam (RT's clip_grad_value_).
    grads = [100.0, -1.0, 3.0, 0.2]
    tx = state.make_optimizer(C.TrainConfig(clip_value=1.0), 10, model="rt")
    ref = optax.adam(optax.exponential_decay(1e-3, 1, 0.9999))
    p, s_tx, s_ref = jnp.zeros(()), tx.init(jnp.zeros(())), ref.init(jnp.zeros(()))
    for g in grads:
        u, s_tx = tx.update(jnp.asarray(g), s_tx, p)
        u_ref, s_ref = ref.update(jnp.clip(jnp.asarray(g), -1.0, 1.0), s_ref, p)
        np.testing.assert_allclose(u, u_ref, rtol=1e-6)


@pytest.fixture(scope="module")
def trained(ds, tmp_path_factory):
    """Each baseline trained for 2 tiny epochs through training.train.train (its published optimiser)."""
    _, d = ds
    out = {}
    for name in NAMES:
        directory = tmp_path_factory.mktemp(name)
        result = train.train(name, TINY[name], registry.resolve_train_config(name, TC), d, directory)
        out[name] = (directory, result)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_tiny_training_run_learns(trained, name):
    directory, result = trained[name]
    meta = checkpoint.read_meta(directory)
    assert result.steps == meta["total_steps"] and "best" in meta
    assert meta["train_config"]["optimizer"] == registry.published_optimizer(name)
    losses = [
        json.loads(x)["loss"] for x in (directory / "log.jsonl").read_text().splitlines() if '"train"' in x
    ]
    assert np.all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < np.mean(losses[:3])


@pytest.mark.parametrize("name", NAMES)
def test_a_run_resumes_under_its_own_configuration(ds, trained, name):
    """The meta.json read back from disk matches the configuration that wrote it (RT's tuple-valued
    state_std once read back as a list and refused every resume), and another value is still refused."""
    _, d = ds
    directory, _ = trained[name]
    tc = registry.resolve_train_config(name, TC)
    train.check_resume(directory, name, TINY[name], tc, d)
    with pytest.raises(checkpoint.CheckpointError, match=r"different configuration \(train_config: lr"):
        train.check_resume(directory, name, TINY[name], dataclasses.replace(tc, lr=tc.lr / 2), d)


def test_evaluate_and_cli_report_the_right_metrics(ds, trained, tmp_path):
    """`dtrt evaluate` on the baselines: ML always, best-of-20 for RT only, and RT's labelled extra."""
    ts, _ = ds
    data = tmp_path / "tiny.npz"
    traj100k.save(data, ts)
    for name in ("rt", "lstm_fc"):  # probabilistic and deterministic (the Transformer is like LSTM+FC)
        js = tmp_path / f"{name}.json"
        cli.main(["evaluate", "--checkpoint", str(trained[name][0]), "--data", str(data), "--json", str(js)])
        r = json.loads(js.read_text())
        assert r["model"] == name and np.isfinite(r["most_likely"]["ade_mm"])
        assert ("best_of_20" in r) == (name == "rt")
        if name == "rt":
            extra = r["extra_metrics"]["min_over_class_means"]
            assert "best-of-20" in extra["description"] and np.isfinite(extra["ade_mm"])
        else:
            assert "extra_metrics" not in r
    # `dtrt train --model lstm_fc` uses the same path and records Franceschi's optimiser.
    out = tmp_path / "cli_lstm"
    cli.main(
        [
            "train", "--data", str(data), "--out", str(out), "--model", "lstm_fc", "--lstm-fc.hidden", "16",
            "--lstm-fc.n-layers", "2", "--lstm-fc.fc-per-output", "4", "--train.epochs", "1",
            "--train.batch-size", "64", "--train.eval-samples", "2",
        ]
    )  # fmt: skip
    meta = checkpoint.read_meta(out)
    assert meta["model"] == "lstm_fc" and meta["train_config"]["optimizer"] == "adam_geometric"
    assert meta["model_config"]["hidden"] == 16
