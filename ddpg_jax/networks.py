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


FEW_OUTPUTS = 8
"""On a GPU an output layer of 2 to ``FEW_OUTPUTS`` units computes its matmul as a multiply and a sum (:func:`dot_as_sum`)."""


def output_dot_general(out_dim: int):
    """The matmul of an output layer of ``out_dim`` units: :func:`dot_as_sum` for a few on a GPU, else ``None``
    (``nn.Dense``'s own). On a CPU a matmul is a library call with nothing to launch, and faster than the sum."""
    return dot_as_sum if 1 < out_dim <= FEW_OUTPUTS and jax.default_backend() == "gpu" else None


def dot_as_sum(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """``nn.Dense``'s matmul for a layer of a few outputs, as a broadcast multiply and a sum over the inputs.

    On a GPU XLA makes a matmul with a few output columns (an actor's actions) a kernel of its own, in the forward
    pass and in both halves of its gradient; as a multiply and a sum it fuses into the kernels around it. A single
    output it already rewrites so. The result is the matmul's to float32 round-off (a GPU's default matmul, TF32, is
    coarser).
    """
    (((contract_lhs,), (contract_rhs,)), batch) = dimension_numbers
    if contract_lhs != lhs.ndim - 1 or contract_rhs != 0 or rhs.ndim != 2 or batch != ((), ()):
        raise ValueError(f"dot_as_sum takes Dense's inputs [..., in] x kernel [in, out], got {dimension_numbers}")
    return jnp.sum(lhs[..., :, None] * rhs, axis=-2, dtype=preferred_element_type)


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
        return nn.Dense(self.out_dim, kernel_init=_final_init, bias_init=_final_init,
                        dot_general=output_dot_general(self.out_dim))(x)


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
