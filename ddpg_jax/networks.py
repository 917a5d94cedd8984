"""Actor and critic MLPs (flax.linen), as in the report: two hidden layers of 256."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS = {"relu": nn.relu, "leaky_relu": nn.leaky_relu, "tanh": nn.tanh}

# DDPG (Lillicrap et al., 2016) initialises the output layers in [-3e-3, 3e-3] so that
# the first actions and Q-values are small and do not saturate tanh.
def _final_init(key, shape, dtype=jnp.float32):
    return jax.random.uniform(key, shape, dtype, minval=-3e-3, maxval=3e-3)


class MLP(nn.Module):
    hidden_sizes: Sequence[int]
    activation: str
    out_dim: int
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for width in self.hidden_sizes:
            x = nn.Dense(width)(x)
            if self.layer_norm:  # between the layer and its activation, as in OpenAI Baselines' DDPG
                x = nn.LayerNorm()(x)
            x = act(x)
        return nn.Dense(self.out_dim, kernel_init=_final_init, bias_init=_final_init)(x)


class Actor(nn.Module):
    """Deterministic policy mu(s): tanh output rescaled to the action bounds."""

    hidden_sizes: Sequence[int]
    activation: str
    action_dim: int
    action_low: tuple  # per-dimension bounds, as floats so the module stays hashable
    action_high: tuple
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs):
        raw = jnp.tanh(MLP(self.hidden_sizes, self.activation, self.action_dim, self.layer_norm)(obs))
        low = jnp.asarray(self.action_low, jnp.float32)
        high = jnp.asarray(self.action_high, jnp.float32)
        return low + (raw + 1.0) * (high - low) / 2.0


class Critic(nn.Module):
    """Q(s, a): the state and action concatenated at the input, as in the report."""

    hidden_sizes: Sequence[int]
    activation: str
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], axis=-1)
        return MLP(self.hidden_sizes, self.activation, 1, self.layer_norm)(x)[..., 0]
