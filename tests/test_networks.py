"""Actor and critic networks: LayerNorm, when asked for, normalises every hidden layer."""

import jax
import jax.numpy as jnp
import pytest

from ddpg_jax.networks import Actor, Critic


def _scale_first_layer(params, factor):
    """Multiply the first Dense layer's kernel and bias: its pre-activations scale by factor."""
    def scale(path, leaf):
        return leaf * factor if "Dense_0" in jax.tree_util.keystr(path) else leaf
    return jax.tree_util.tree_map_with_path(scale, params)


@pytest.mark.parametrize("layer_norm", [False, True])
def test_layer_norm_makes_the_critic_invariant_to_the_first_layers_scale(layer_norm):
    critic = Critic((16, 16), "relu", layer_norm)
    obs, action = jax.random.normal(jax.random.key(0), (8, 3)), jax.random.normal(jax.random.key(1), (8, 2))
    params = critic.init(jax.random.key(2), obs, action)
    q = critic.apply(params, obs, action)
    q_scaled = critic.apply(_scale_first_layer(params, 100.0), obs, action)
    if layer_norm:
        # LayerNorm(100 z) = LayerNorm(z) (up to its epsilon): the scale never reaches Q.
        assert jnp.allclose(q_scaled, q, rtol=1e-3, atol=1e-6)
        assert any("LayerNorm" in jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(params)[0])
    else:
        # ReLU is positively homogeneous: without normalisation Q (less its output bias) scales 100x.
        bias = params["params"]["MLP_0"]["Dense_2"]["bias"]
        assert jnp.allclose(q_scaled - bias, 100.0 * (q - bias), rtol=1e-3, atol=1e-5)


def test_layer_norm_actor_stays_within_the_action_bounds():
    actor = Actor((16, 16), "relu", 2, (-1.0, -2.0), (1.0, 2.0), layer_norm=True)
    obs = 1e3 * jax.random.normal(jax.random.key(0), (64, 3))
    params = actor.init(jax.random.key(1), obs)
    a = actor.apply(params, obs)
    assert a.shape == (64, 2)
    assert bool(jnp.all(jnp.abs(a) <= jnp.array([1.0, 2.0])))
