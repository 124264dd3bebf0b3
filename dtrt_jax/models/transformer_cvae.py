"""One DTRT branch: a Transformer conditional VAE with a per-step Gaussian-mixture head (docs/design.md §5.1).

    X = standardised history [p_rel, v, a, extra] (B, T_obs, F)          Y = future (B, T_fut, 3)
    past encoder      h_X = SelfAttn^n(Embed(X))            pooled -> MLP -> p(Z|X)   = N(μ_p, σ_p²)
    future encoder    h_Y = [SelfAttn, CrossAttn(h_Y -> h_X), FF]^m(Embed(Y)) pooled -> MLP -> q(Z|X,Y)
    decoder           one query per future step: PE(T_obs + k) + W [Z, Conv_t(X)],
                      [causal SelfAttn, CrossAttn(-> h_X), FF]^l -> GMM over the step's displacement
    positions         Ŷ_k = Σ_{j<=k} d_j  (``output="displacement"``: displacements integrated, as RT
                      integrates velocities), or the GMM is over Ŷ_k itself (``output="position"``)

Embed = linear projection of the per-step features concatenated with a sinusoidal encoding of the time index,
then a linear map to d_model. Blocks are pre-norm (LayerNorm before attention and feed-forward). The GMM lives
in standardised units (displacements by the data's per-axis velocity std × dt, positions by the RMS of the
future positions), so its scales are O(1).

Loss (docs/design.md §5.1, weights named w_kl and w_nll; κ is the role-allocation coefficient elsewhere):
    L = w_kl(t) · max(KL(q(Z|X,Y) ‖ p(Z|X)), free_bits) − w_nll · E_q[Σ_k log p(d_k | X, Z)]
with Z drawn from q by reparameterisation and w_kl ramping linearly over ``kl_anneal_steps``.

Most likely: Z = mean of p(Z|X), each step's outcome = the mean of its heaviest component (the usual
shortcut for the mixture's mode). Best-of-N: Z ~ p(Z|X), each step drawn from its mixture (independently,
as the model factorises given Z), integrated when the outcome is a displacement.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.models import base, gmm


class _Weights(nn.Module):
    """The ``kernel`` (of the shape given) and ``bias`` (its last axis) of an ``nn.Dense`` or ``nn.Conv``
    (same names, LeCun-normal and zero initialisation), returned unapplied so that products of weights can
    be formed first (and folded into constants when the weights are)."""

    @nn.compact
    def __call__(self, kernel_shape: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), kernel_shape)
        return kernel, self.param("bias", nn.initializers.zeros, kernel_shape[-1:])


class Embed(nn.Module):
    """Linear projection of per-step features ++ sinusoidal encoding of the time index -> d_model:
    W₂ [W₁ x + b₁; PE(t)] + b₂, evaluated as x (W₁ W₂ₐ) + (b₁ W₂ₐ + PE(t) W₂ᵦ + b₂) with W₂ = [W₂ₐ; W₂ᵦ]
    (one product per input once the weights are constants; ``t`` numpy: PE a constant too). The parameters
    are those of the two ``nn.Dense`` it replaced (``Dense_0``, ``Dense_1``)."""

    d_model: int
    d_pos: int

    @nn.compact
    def __call__(self, x: jax.Array, t) -> jax.Array:
        d_feat = self.d_model - self.d_pos
        w1, b1 = _Weights(name="Dense_0")((x.shape[-1], d_feat))
        w2, b2 = _Weights(name="Dense_1")((self.d_model, self.d_model))
        w2a, w2b = w2[:d_feat], w2[d_feat:]
        pe = jnp.asarray(base.sinusoidal_encoding(t, self.d_pos), w2b.dtype)  # (T, d_pos), the weights' dtype
        return x @ (w1 @ w2a) + (b1 @ w2a + pe @ w2b + b2)


class LayerNorm(nn.Module):
    """Layer normalisation over the last axis: (x − E[x]) / √(Var[x] + ε) · scale + bias, Var[x] =
    max(E[x²] − E[x]², 0), ε = 1e-6: ``flax.linen.LayerNorm``'s value and parameters (``scale``, ``bias``),
    with both moments taken by one reduction (Flax's takes two)."""

    epsilon: float = 1e-6

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        d = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (d,))
        bias = self.param("bias", nn.initializers.zeros, (d,))
        moments = jnp.mean(jnp.stack([x, x * x], axis=-2), axis=-1)  # (..., 2): E[x], E[x²]
        mean, mean_sq = moments[..., :1], moments[..., 1:]
        var = jnp.maximum(mean_sq - mean * mean, 0.0)
        return (x - mean) * jax.lax.rsqrt(var + self.epsilon) * scale + bias


class Attention(nn.Module):
    """Multi-head scaled dot-product attention: softmax(q kᵀ / √d_h) v per head, then the output projection.

    The parameters are those of ``flax.linen.MultiHeadDotProductAttention`` (``query``, ``key``, ``value``:
    kernel (d_in, H, d_h), bias (H, d_h); ``out``: kernel (H, d_h, d), bias (d,)), so either loads the
    other's checkpoints. The attention itself is ``jax.nn.dot_product_attention`` (XLA's fused softmax in
    float32; cuDNN's kernel where the backend offers it for the dtype), the causal mask its ``is_causal``.
    Q, K and V stay three products: a product of the concatenated kernels is split again by three slices,
    which XLA does not fuse into the next product (docs/design.md §5.1).

    x: (B, T, d) queries; memory: (B, S, d_m) keys and values (None: self-attention); causal: query t sees
    keys <= t (self-attention only). Returns (B, T, d).
    """

    num_heads: int
    qkv_features: int

    @nn.compact
    def __call__(self, x: jax.Array, memory: jax.Array | None = None, causal: bool = False) -> jax.Array:
        if causal and memory is not None:
            raise ValueError("a causal mask applies to self-attention only")
        heads = (self.num_heads, self.qkv_features // self.num_heads)
        src = x if memory is None else memory
        q = nn.DenseGeneral(heads, name="query")(x)
        k = nn.DenseGeneral(heads, name="key")(src)
        v = nn.DenseGeneral(heads, name="value")(src)
        o = jax.nn.dot_product_attention(q, k, v, is_causal=causal)  # (B, T, H, d_h)
        return nn.DenseGeneral(x.shape[-1], axis=(-2, -1), name="out")(o)


class Block(nn.Module):
    """Pre-norm Transformer block: self-attention (causal if asked), optional cross-attention to ``memory``,
    feed-forward."""

    d_model: int
    n_heads: int
    d_ff: int
    cross: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, causal: bool = False, memory: jax.Array | None = None):
        h = LayerNorm()(x)
        x = x + Attention(self.n_heads, self.d_model, name="self_attn")(h, causal=causal)
        if self.cross:
            h = LayerNorm()(x)
            x = x + Attention(self.n_heads, self.d_model, name="cross_attn")(h, memory)
        h = LayerNorm()(x)
        h = nn.Dense(self.d_ff)(h)
        return x + nn.Dense(self.d_model)(nn.gelu(h))


class GaussianHead(nn.Module):
    """Pooled tokens -> MLP -> (mean, log-variance) of a diagonal Gaussian over Z."""

    d_hidden: int
    latent_dim: int

    @nn.compact
    def __call__(self, pooled: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = nn.gelu(nn.Dense(self.d_hidden)(pooled))
        out = nn.Dense(2 * self.latent_dim)(h)
        mu, log_var = jnp.split(out, 2, axis=-1)
        return mu, jnp.clip(log_var, -12.0, 6.0)


def _pool(h: jax.Array) -> jax.Array:
    """Mean over tokens ++ the last token (the latest state carries most of the information)."""
    return jnp.concatenate([h.mean(axis=-2), h[..., -1, :]], axis=-1)


class TransformerCVAE(nn.Module):
    cfg: C.TransformerCVAEConfig
    t_obs: int
    t_fut: int

    def setup(self):
        c = self.cfg
        self.past_embed = Embed(c.d_model, c.d_pos)
        self.past_blocks = [Block(c.d_model, c.n_heads, c.d_ff) for _ in range(c.n_past_layers)]
        self.past_norm = LayerNorm()
        self.prior_head = GaussianHead(c.d_model, c.latent_dim)
        self.future_embed = Embed(c.d_model, c.d_pos)
        self.future_blocks = [
            Block(c.d_model, c.n_heads, c.d_ff, cross=True) for _ in range(c.n_future_layers)
        ]
        self.future_norm = LayerNorm()
        self.posterior_head = GaussianHead(c.d_model, c.latent_dim)
        self.conv = _Weights()  # nn.Conv(d, kernel (conv_kernel,), padding "CAUSAL")'s parameters
        self.conv_proj = _Weights()  # nn.Dense(d) on the flattened convolution
        self.query_proj = _Weights()  # nn.Dense(d) on [Z, conv_proj]
        self.query_pos = nn.Dense(c.d_model)
        self.decoder_blocks = [
            Block(c.d_model, c.n_heads, c.d_ff, cross=True) for _ in range(c.n_decoder_layers)
        ]
        self.decoder_norm = LayerNorm()
        self.out = nn.Dense(gmm.n_raw(c.n_components, 3, c.covariance))

    # -- the three parts ---------------------------------------------------------------------------------

    def encode_past(self, x: jax.Array):
        """x: (B, T_obs, F) -> memory (B, T_obs, d), prior (μ_p, log σ_p²) each (B, Z)."""
        h = self.past_embed(x, np.arange(self.t_obs, dtype=np.float32))
        for blk in self.past_blocks:
            h = blk(h)
        h = self.past_norm(h)
        return h, self.prior_head(_pool(h))

    def encode_future(self, y: jax.Array, memory: jax.Array):
        """y: (B, T_fut, 6) standardised future [positions, velocities] -> posterior (μ_q, log σ_q²)."""
        h = self.future_embed(y, self.t_obs + np.arange(self.t_fut, dtype=np.float32))
        for blk in self.future_blocks:
            h = blk(h, memory=memory)
        h = self.future_norm(h)
        return self.posterior_head(jnp.concatenate([_pool(h), _pool(memory)], axis=-1))

    def decoder_queries(self, z: jax.Array, x: jax.Array) -> jax.Array:
        """One query token per future step from [Z, Conv_t(X)] and the step's time: (B, T_fut, d).

        q = W_q [Z; W_p vec(Conv_t(X)) + b_p] + b_q + W_pos PE(T_obs + k), with the causal convolution
        Conv_t(X)_t = Σ_j X_{t+j−K+1} W_c[j] + b_c (zeros before the first step). Everything between X and q
        is linear, so it is evaluated as vec(X) W_X + Z W_Z + b with W_X = (the convolution as a matrix) W_p
        W_q,X: two products once the weights are constants (three, the convolution one of them, before).
        """
        c = self.cfg
        d, k_size, t_obs = c.d_model, c.conv_kernel, self.t_obs
        w_c, b_c = self.conv((k_size, x.shape[-1], d))  # (K, F, d)
        w_p, b_p = self.conv_proj((t_obs * d, d))
        w_q, b_q = self.query_proj((z.shape[-1] + d, d))
        w_p3 = w_p.reshape(t_obs, d, d)  # (T_obs, d_conv, d)
        # input step s reaches output step t = s + K - 1 - j through tap j (when t < T_obs)
        w_x = sum(
            jnp.einsum(
                "fo,toe->tfe", w_c[j], jnp.pad(w_p3[k_size - j - 1 :], ((0, k_size - 1 - j), (0, 0), (0, 0)))
            )
            for j in range(k_size)
        )  # (T_obs, F, d): vec(X) -> conv_proj's output
        w_qz, w_qc = w_q[: z.shape[-1]], w_q[z.shape[-1] :]
        bias = (jnp.einsum("o,toe->e", b_c, w_p3) + b_p) @ w_qc + b_q
        q = (z @ w_qz + x.reshape(*x.shape[:-2], -1) @ (w_x.reshape(-1, d) @ w_qc) + bias)[..., None, :]
        t = self.t_obs + np.arange(self.t_fut, dtype=np.float32)
        return q + self.query_pos(jnp.asarray(base.sinusoidal_encoding(t, self.cfg.d_pos), q.dtype))

    def decode_tokens(self, q: jax.Array, memory: jax.Array) -> jax.Array:
        """Query tokens (B, T_fut, d) -> raw GMM parameters (B, T_fut, n_raw). Step k attends to steps <= k."""
        h = q
        for blk in self.decoder_blocks:
            h = blk(h, causal=True, memory=memory)
        return self.out(self.decoder_norm(h))

    def decode(self, z: jax.Array, x: jax.Array, memory: jax.Array) -> jax.Array:
        return self.decode_tokens(self.decoder_queries(z, x), memory)

    def __call__(self, x: jax.Array, y: jax.Array, z_noise: jax.Array):
        """Every part once (used by ``init``): x (B, T_obs, F), y (B, T_fut, 6), z_noise (B, Z)."""
        memory, prior = self.encode_past(x)
        mu_q, lv_q = self.encode_future(y, memory)
        z = mu_q + jnp.exp(0.5 * lv_q) * z_noise
        return self.decode(z, x, memory), prior, (mu_q, lv_q)


def kl_diag_gaussians(mu_q, lv_q, mu_p, lv_p) -> jax.Array:
    """KL(N(μ_q, e^{lv_q}) ‖ N(μ_p, e^{lv_p})), summed over the last axis."""
    return 0.5 * jnp.sum(lv_p - lv_q + (jnp.exp(lv_q) + (mu_q - mu_p) ** 2) / jnp.exp(lv_p) - 1.0, axis=-1)


COMPUTE_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
"""the dtypes `make_model`'s predictions may run the network in"""


def compute_dtype(name: str):
    """The jnp dtype of a `COMPUTE_DTYPES` name (a ValueError naming the choices otherwise)."""
    if name not in COMPUTE_DTYPES:
        raise ValueError(f"compute_dtype must be one of {sorted(COMPUTE_DTYPES)}, got {name!r}")
    return COMPUTE_DTYPES[name]


def make_model(
    cfg: C.TransformerCVAEConfig,
    stats: base.StatsLike,
    t_obs: int,
    t_fut: int,
    dt: float,
    compute_dtype_name: str = "float32",
) -> base.ModelFns:
    """The branch as pure functions. ``stats`` (standardisation) and ``dt`` are baked in as constants.

    ``compute_dtype_name`` "bfloat16" runs the network of the predictions (``most_likely``, ``sample``) in
    bfloat16: the weights and the standardised features are cast to it, every product and activation of
    the embedding, the blocks and the heads is bfloat16 (the attention logits are formed in float32, as
    ``jax.nn.dot_product_attention`` does; LayerNorm's and the pooling's means accumulate in float32, as
    ``jnp.mean`` does), and the head's raw output is cast back to float32 before the mixture is
    read and its displacements are integrated to positions. Training (``loss``) stays float32."""
    module = TransformerCVAE(cfg, t_obs, t_fut)
    cdt = compute_dtype(compute_dtype_name)

    def cast(params):
        if cdt == jnp.float32:
            return params
        return jax.tree.map(lambda a: a.astype(cdt) if jnp.issubdtype(a.dtype, jnp.floating) else a, params)

    n_feat = base.n_features(stats, cfg.absolute_position)
    vel_std = np.asarray(stats.in_std)[3:6]
    if cfg.output == "displacement":
        out_scale = jnp.asarray(vel_std * dt, jnp.float32)  # displacement per step, m
    elif cfg.output == "position":
        out_scale = jnp.asarray(stats.fut_std, jnp.float32)  # position relative to the last observation, m
    else:
        raise ValueError(f"output must be 'displacement' or 'position', got {cfg.output!r}")
    fut_scale = jnp.asarray(np.concatenate([np.asarray(stats.fut_std), vel_std]), jnp.float32)
    K = cfg.n_components

    def features(h):
        return base.standardised_features(h, stats, cfg.absolute_position)

    def init(key, example):
        x = features(example)
        if x.shape[-1] != n_feat:
            raise ValueError(f"model expects {n_feat} input features, the data give {x.shape[-1]}")
        y = jnp.zeros((x.shape[0], t_fut, 6), x.dtype)
        return module.init(key, x, y, jnp.zeros((x.shape[0], cfg.latent_dim), x.dtype))

    def mixture(params, z, x, memory):
        raw = module.apply(params, z, x, memory, method=TransformerCVAE.decode)
        return gmm.from_raw(raw.astype(jnp.float32), K, 3, cfg.covariance)

    def loss(params, w, key, step):
        x = features(w)
        y = jnp.concatenate([w.fut_pos, w.fut_vel], axis=-1) / fut_scale
        target = (base.displacements(w.fut_pos) if cfg.output == "displacement" else w.fut_pos) / out_scale
        memory, (mu_p, lv_p) = module.apply(params, x, method=TransformerCVAE.encode_past)
        mu_q, lv_q = module.apply(params, y, memory, method=TransformerCVAE.encode_future)
        z = mu_q + jnp.exp(0.5 * lv_q) * jax.random.normal(key, mu_q.shape, mu_q.dtype)
        g = mixture(params, z, x, memory)
        log_lik = gmm.log_prob(g, target).sum(axis=-1)  # (B,) summed over steps
        nll = -log_lik.mean()
        kl = kl_diag_gaussians(mu_q, lv_q, mu_p, lv_p).mean()
        w_kl = cfg.w_kl * jnp.minimum(1.0, step / max(cfg.kl_anneal_steps, 1))
        total = cfg.w_nll * nll + w_kl * jnp.maximum(kl, cfg.free_bits)
        # The NLL in metres (the standardisation's log-Jacobian added back), comparable across data sets.
        nll_m = nll + t_fut * jnp.sum(jnp.log(out_scale))
        return total, {"loss": total, "nll": nll, "nll_m": nll_m, "kl": kl, "w_kl": w_kl}

    def integrate(d):
        d = d * out_scale
        return jnp.cumsum(d, axis=-2) if cfg.output == "displacement" else d

    def most_likely(params, h):
        params, x = cast(params), features(h).astype(cdt)
        memory, (mu_p, _) = module.apply(params, x, method=TransformerCVAE.encode_past)
        return integrate(gmm.heaviest_mean(mixture(params, mu_p, x, memory)))

    def sample(params, h, key, n):
        params, x = cast(params), features(h).astype(cdt)
        memory, (mu_p, lv_p) = module.apply(params, x, method=TransformerCVAE.encode_past)

        def one(k):
            k_z, k_y = jax.random.split(k)
            z = mu_p + jnp.exp(0.5 * lv_p) * jax.random.normal(k_z, mu_p.shape, mu_p.dtype)
            return integrate(gmm.sample(mixture(params, z, x, memory), k_y))

        return jnp.moveaxis(jax.vmap(one)(jax.random.split(key, n)), 0, 1)

    return base.ModelFns(init=init, loss=loss, most_likely=most_likely, sample=sample)
