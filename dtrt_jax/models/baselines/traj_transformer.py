"""Trajectory Transformer (Giuliari et al., ICPR 2020, "individual TF"): a vanilla encoder–decoder
Transformer over normalised velocities, decoded greedily one step at a time. Deterministic.

    encoder input   u_t = (v_t − μ_v) / σ_v                        (B, T_obs, 3), observed velocities
    decoder input   [start, (u_fut_1, 0), ..., (u_fut_{T-1}, 0)]    (B, T_fut, 4); start = (0, 0, 0, 1)
    embeddings      Linear(·) √d_model + sinusoidal position, dropout
    blocks          pre-norm (x + Dropout(f(LayerNorm(x)))), final LayerNorm, as the Annotated Transformer
                    the authors build on; the decoder's self-attention has a causal mask
    output          Linear -> 4 channels: a normalised velocity and a "token" channel
    loss            mean_t ‖û_t − u_t‖₂ + mean_t |ĉ_t|                 (their pairwise-distance loss)
    prediction      greedy: feed each output (all 4 channels) back as the next decoder input, T_fut times;
                    positions = Σ_{j<=k} (û_j σ_v + μ_v) dt (relative to the last observed point)

Training uses teacher forcing (ground-truth velocities as decoder inputs) with the causal mask, exactly as
the original. Weight matrices are Xavier-uniform (their init); biases start at zero.

Sizes (``C.TrajTransformerConfig``): the original is d_model 512, 6 + 6 layers, 8 heads, d_ff 2048 for
ETH/UCY (a few thousand trajectories); for Traj100k's simpler, smoother motion we use a smaller one (see the
config) and record its parameter count with every result. The encoder reads all T_obs observed velocities
(the original drops the first, undefined there; ours is a real backward difference). Their optimiser is the
Noam schedule; here it gets DTRT's AdamW warm-up + cosine schedule (the same family: warm-up, then decay),
so both Transformers get the same tuning budget.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.models import base

_xavier = nn.initializers.xavier_uniform()


class Block(nn.Module):
    """Pre-norm Transformer layer: self-attention (masked), optional cross-attention, feed-forward."""

    d_model: int
    n_heads: int
    d_ff: int
    dropout: float
    cross: bool = False

    @nn.compact
    def __call__(self, x, mask=None, memory=None, train: bool = False):
        det = not train

        def attn(name):
            return nn.MultiHeadDotProductAttention(
                num_heads=self.n_heads,
                qkv_features=self.d_model,
                dropout_rate=self.dropout,
                kernel_init=_xavier,
                name=name,
            )

        drop = nn.Dropout(self.dropout)
        h = nn.LayerNorm()(x)
        x = x + drop(attn("self_attn")(h, h, h, mask=mask, deterministic=det), deterministic=det)
        if self.cross:
            h = nn.LayerNorm()(x)
            x = x + drop(attn("cross_attn")(h, memory, memory, deterministic=det), deterministic=det)
        h = nn.LayerNorm()(x)
        h = nn.Dense(self.d_ff, kernel_init=_xavier)(h)
        h = nn.Dense(self.d_model, kernel_init=_xavier)(drop(nn.relu(h), deterministic=det))
        return x + drop(h, deterministic=det)


def _positions(T: int, d: int) -> jax.Array:
    """The Transformer's sinusoidal encoding PE[t, 2i] = sin(t / 10000^{2i/d}), PE[t, 2i+1] = cos(...)."""
    t = np.arange(T)[:, None]
    div = np.exp(np.arange(0, d, 2) * (-math.log(10000.0) / d))
    pe = np.zeros((T, d), np.float32)
    pe[:, 0::2] = np.sin(t * div)
    pe[:, 1::2] = np.cos(t * div)[:, : d // 2]
    return jnp.asarray(pe)


class TrajTransformer(nn.Module):
    cfg: C.TrajTransformerConfig
    t_fut: int

    def setup(self):
        c = self.cfg
        self.enc_embed = nn.Dense(c.d_model, kernel_init=_xavier)
        self.dec_embed = nn.Dense(c.d_model, kernel_init=_xavier)
        self.enc_blocks = [Block(c.d_model, c.n_heads, c.d_ff, c.dropout) for _ in range(c.n_encoder_layers)]
        self.dec_blocks = [
            Block(c.d_model, c.n_heads, c.d_ff, c.dropout, cross=True) for _ in range(c.n_decoder_layers)
        ]
        self.enc_norm = nn.LayerNorm()
        self.dec_norm = nn.LayerNorm()
        self.generator = nn.Dense(4, kernel_init=_xavier)
        self.drop = nn.Dropout(c.dropout)

    def _embed(self, dense, x, train):
        h = dense(x) * math.sqrt(self.cfg.d_model) + _positions(x.shape[-2], self.cfg.d_model)
        return self.drop(h, deterministic=not train)

    def encode(self, u: jax.Array, train: bool = False) -> jax.Array:
        """u: (B, T_obs, 3) normalised observed velocities -> memory (B, T_obs, d_model)."""
        h = self._embed(self.enc_embed, u, train)
        for blk in self.enc_blocks:
            h = blk(h, train=train)
        return self.enc_norm(h)

    def decode(self, dec_in: jax.Array, memory: jax.Array, train: bool = False) -> jax.Array:
        """dec_in: (B, T, 4) decoder inputs -> (B, T, 4) outputs; output t reads inputs <= t only."""
        mask = nn.make_causal_mask(jnp.ones(dec_in.shape[:-1], bool))
        h = self._embed(self.dec_embed, dec_in, train)
        for blk in self.dec_blocks:
            h = blk(h, mask=mask, memory=memory, train=train)
        return self.generator(self.dec_norm(h))

    def __call__(self, u, dec_in, train: bool = False):
        return self.decode(dec_in, self.encode(u, train), train)


def start_token(batch: int, dtype=jnp.float32) -> jax.Array:
    """The start-of-sequence decoder input (0, 0, 0, 1): (B, 1, 4)."""
    return jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype), (batch, 1, 4))


def make_model(
    cfg: C.TrajTransformerConfig, stats: base.StatsLike, t_obs: int, t_fut: int, dt: float
) -> base.ModelFns:
    """The Trajectory Transformer as :class:`~dtrt_jax.models.base.ModelFns` (``sample`` is None)."""
    module = TrajTransformer(cfg, t_fut)
    v_mean = jnp.asarray(np.asarray(stats.in_mean)[3:6], jnp.float32)
    v_std = jnp.asarray(np.asarray(stats.in_std)[3:6], jnp.float32)

    def norm(v):
        return (v - v_mean) / v_std

    def teacher_inputs(u_fut):
        B = u_fut.shape[0]
        shifted = jnp.concatenate([u_fut[:, :-1], jnp.zeros((B, t_fut - 1, 1), u_fut.dtype)], axis=-1)
        return jnp.concatenate([start_token(B, u_fut.dtype), shifted], axis=1)

    def init(key, example):
        u = norm(example.past_vel)
        return module.init(key, u, teacher_inputs(jnp.zeros((u.shape[0], t_fut, 3), u.dtype)))

    def loss(params, w, key, step):
        del step
        u_fut = norm(w.fut_vel)
        out = module.apply(params, norm(w.past_vel), teacher_inputs(u_fut), True, rngs={"dropout": key})
        # sqrt(|d|^2 + eps^2): the L2 distance with a finite gradient at zero (PyTorch adds eps to d).
        dist = jnp.sqrt(jnp.sum((out[..., :3] - u_fut) ** 2, axis=-1) + 1e-12).mean()
        token = jnp.abs(out[..., 3]).mean()
        total = dist + token
        return total, {"loss": total, "velocity_l2": dist, "token_l1": token}

    def greedy(params, h):
        """Normalised decoder outputs (B, T_fut, 4), each step decoded from the previous outputs: the
        decoder input grows by one token per step (as the original; output t reads inputs <= t)."""
        memory = module.apply(params, norm(h.past_vel), method=TrajTransformer.encode)
        dec = start_token(memory.shape[0], memory.dtype)
        for _ in range(t_fut):
            out = module.apply(params, dec, memory, method=TrajTransformer.decode)[:, -1:]
            dec = jnp.concatenate([dec, out], axis=1)
        return dec[:, 1:]

    def most_likely(params, h):
        v = greedy(params, h)[..., :3] * v_std + v_mean
        return jnp.cumsum(v * dt, axis=-2)

    return base.ModelFns(init=init, loss=loss, most_likely=most_likely, sample=None)
