"""LSTM+FC (Franceschi et al., IROS 2023): a stacked LSTM read at the last observed step, then two
fully connected layers emitting every future position at once. Deterministic.

    X = standardised history [p_rel, v, a] (B, T_obs, 9)           (the data set's statistics)
    h = LSTM_250^3(X)[last]                                          3 layers, hidden 250
    Ŷ = FC_{T_fut·3}(SiLU(FC_{100·3}(SiLU(h))))  reshaped (B, T_fut, 3), in units of the future RMS
    loss = mean (Ŷ − Y / fut_std)²                                   (MSE on the standardised positions)

As published (the authors' ``rnn_lstm.py``/``lstm_train.py``): the intermediate layer has 100 units per
output dimension, LSTM weights are Xavier-uniform with biases 0.01, Linear layers PyTorch's default; the
optimiser is Adam 1e-3 with a per-epoch geometric decay (``TrainConfig.optimizer = "adam_geometric"``).
Their network predicts normalised absolute positions; under the RT protocol every model predicts positions
relative to the last observed point, standardised by the data's per-axis RMS. Extra channels (force) are
ignored: on Traj100k there are none.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dtrt_jax import config as C
from dtrt_jax.models import base
from dtrt_jax.models.baselines.layers import Linear, LSTMCell, lstm_step


class LSTMFC(nn.Module):
    cfg: C.LSTMFCConfig
    t_fut: int
    n_in: int

    def setup(self):
        c = self.cfg
        self.cells = [
            LSTMCell(c.hidden, self.n_in if i == 0 else c.hidden, init="xavier") for i in range(c.n_layers)
        ]
        self.fc_mid = Linear(c.hidden, c.fc_per_output * 3)
        self.fc_out = Linear(c.fc_per_output * 3, self.t_fut * 3)

    def __call__(self, x: jax.Array) -> jax.Array:
        """x: (B, T_obs, n_in) -> standardised future positions (B, T_fut, 3)."""
        B = x.shape[0]
        H = self.cfg.hidden
        weights = [cell.weights for cell in self.cells]

        def step(carries, x_t):
            new, inp = [], x_t
            for w, carry in zip(weights, carries, strict=True):
                carry = lstm_step(*w, carry, inp)
                new.append(carry)
                inp = carry[0]
            return new, None

        carries = [(jnp.zeros((B, H), x.dtype),) * 2 for _ in self.cells]
        carries, _ = jax.lax.scan(step, carries, jnp.swapaxes(x, 0, 1))
        inp = carries[-1][0]
        h = self.fc_mid(nn.silu(inp))
        return self.fc_out(nn.silu(h)).reshape(B, self.t_fut, 3)


def make_model(
    cfg: C.LSTMFCConfig, stats: base.StatsLike, t_obs: int, t_fut: int, dt: float
) -> base.ModelFns:
    """LSTM+FC as :class:`~dtrt_jax.models.base.ModelFns` (``sample`` is None: deterministic)."""
    del dt
    mean = jnp.asarray(np.asarray(stats.in_mean)[:9], jnp.float32)
    std = jnp.asarray(np.asarray(stats.in_std)[:9], jnp.float32)
    fut_std = jnp.asarray(stats.fut_std, jnp.float32)
    module = LSTMFC(cfg, t_fut, 9)

    def features(h):
        return (jnp.concatenate([h.past_pos, h.past_vel, h.past_acc], axis=-1) - mean) / std

    def init(key, example):
        return module.init(key, features(example))

    def loss(params, w, key, step):
        del key, step
        pred = module.apply(params, features(w))
        mse = jnp.mean((pred - w.fut_pos / fut_std) ** 2)
        return mse, {"loss": mse, "mse": mse}

    def most_likely(params, h):
        return module.apply(params, features(h)) * fut_std

    return base.ModelFns(init=init, loss=loss, most_likely=most_likely, sample=None)
