"""Recurrent and linear layers with PyTorch's parameter layout and initialisation.

The baselines are ports of PyTorch models; these layers keep their parameter counts (an LSTM or GRU has an
input and a hidden bias per gate, unlike Flax's cells) and their default initialisation, so a port starts
from the same distribution of weights as the original.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp


def torch_uniform(bound: float):
    """PyTorch's default init of Linear/LSTM/GRU parameters: U(−bound, bound)."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def xavier_uniform(fan_in: int, fan_out: int):
    """``torch.nn.init.xavier_uniform_``: U(±√(6 / (fan_in + fan_out)))."""
    return torch_uniform(math.sqrt(6.0 / (fan_in + fan_out)))


class Linear(nn.Module):
    """``y = x W + b`` with PyTorch's layout and default init (bound 1/√fan_in). Parameters are set up
    eagerly (``in_features`` given), so a parent may read ``kernel``/``bias`` inside a ``lax.scan`` body."""

    in_features: int
    features: int

    def setup(self):
        init = torch_uniform(1.0 / math.sqrt(self.in_features))
        self.kernel = self.param("kernel", init, (self.in_features, self.features))
        self.bias = self.param("bias", init, (self.features,))

    def __call__(self, x: jax.Array) -> jax.Array:
        return x @ self.kernel + self.bias


def lstm_step(w_ih, w_hh, b_ih, b_hh, carry, x):
    """One PyTorch LSTM step: carry (h, c) each (..., H), x (..., in) -> (h', c')."""
    h, c = carry
    g = x @ w_ih + b_ih + h @ w_hh + b_hh
    i, f, gg, o = jnp.split(g, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(gg)
    return jax.nn.sigmoid(o) * jnp.tanh(c), c


def gru_step(w_hh, b_hh, gi, h):
    """One PyTorch GRU step from the input projection gi (..., 3H) and h (..., H) -> h'."""
    gh = h @ w_hh + b_hh
    ir, iu, i_n = jnp.split(gi, 3, axis=-1)
    hr, hu, hn = jnp.split(gh, 3, axis=-1)
    r = jax.nn.sigmoid(ir + hr)
    u = jax.nn.sigmoid(iu + hu)
    n = jnp.tanh(i_n + r * hn)
    return (1.0 - u) * n + u * h


class LSTMCell(nn.Module):
    """PyTorch LSTM cell (gates i, f, g, o; input and hidden biases), one fused matmul per input.

    c' = f ⊙ c + i ⊙ g,  h' = o ⊙ tanh(c'),  [i, f, g, o] = σ/σ/tanh/σ(W_i x + b_i + W_h h + b_h).
    init: "torch" (U(±1/√H) everywhere, PyTorch's default) or "xavier" (Xavier-uniform weights, biases
    0.01: Franceschi's ``init_weights``).
    """

    hidden: int
    in_features: int
    init: str = "torch"

    def setup(self):
        H = self.hidden
        if self.init == "xavier":
            w_i, w_h = xavier_uniform(self.in_features, 4 * H), xavier_uniform(H, 4 * H)
            b = nn.initializers.constant(0.01)
        elif self.init == "torch":
            w_i = w_h = b = torch_uniform(1.0 / math.sqrt(H))
        else:
            raise ValueError(f"LSTMCell.init: 'torch' or 'xavier', got {self.init!r}")
        self.w_ih = self.param("w_ih", w_i, (self.in_features, 4 * H))
        self.w_hh = self.param("w_hh", w_h, (H, 4 * H))
        self.b_ih = self.param("b_ih", b, (4 * H,))
        self.b_hh = self.param("b_hh", b, (4 * H,))

    @property
    def weights(self) -> tuple:
        """(w_ih, w_hh, b_ih, b_hh): the arguments of :func:`lstm_step` (for ``lax.scan`` bodies)."""
        return self.w_ih, self.w_hh, self.b_ih, self.b_hh

    def __call__(self, carry, x):
        return lstm_step(*self.weights, carry, x)


class GRUCell(nn.Module):
    """PyTorch GRU cell. ``input_gates`` is split from the recurrence so a constant part of the input is
    projected once, not every step (RT's decoder input [z, x] never changes along the horizon).

    r = σ(W_ir x + b_ir + W_hr h + b_hr), u = σ(W_iu x + b_iu + W_hu h + b_hu),
    n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn)),  h' = (1 − u) ⊙ n + u ⊙ h.
    """

    hidden: int
    in_features: int

    def setup(self):
        init = torch_uniform(1.0 / math.sqrt(self.hidden))
        H = self.hidden
        self.w_ih = self.param("w_ih", init, (self.in_features, 3 * H))
        self.w_hh = self.param("w_hh", init, (H, 3 * H))
        self.b_ih = self.param("b_ih", init, (3 * H,))
        self.b_hh = self.param("b_hh", init, (3 * H,))

    def input_gates(self, x: jax.Array, rows: slice = slice(None), bias: bool = True) -> jax.Array:
        """W_i[rows] x (+ b_i): the input projection of a slice of the input features."""
        out = x @ self.w_ih[rows]
        return out + self.b_ih if bias else out

    def __call__(self, gi: jax.Array, h: jax.Array) -> jax.Array:
        """gi: the input projection (B.., 3H) from :meth:`input_gates`; h: (B.., H) -> h'."""
        return gru_step(self.w_hh, self.b_hh, gi, h)
