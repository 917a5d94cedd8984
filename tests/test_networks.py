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


LOW, HIGH = (-2.0, 0.5), (1.0, 3.0)  # asymmetric bounds, so the rescale is seen


def _output_layer(params, bias):
    """Zero the last Dense layer's kernel and set its bias: the actor's pre-tanh output is ``bias``."""
    def set_(path, leaf):
        name = jax.tree_util.keystr(path)
        if "Dense_2" not in name:
            return leaf
        return jnp.broadcast_to(jnp.asarray(bias, leaf.dtype), leaf.shape) if "bias" in name else jnp.zeros_like(leaf)
    return jax.tree_util.tree_map_with_path(set_, params)


@pytest.mark.parametrize("layer_norm", [False, True])
def test_actor_maps_tanh_onto_the_action_bounds(layer_norm):
    actor = Actor((16, 16), "relu", 2, LOW, HIGH, layer_norm)
    obs = jax.random.normal(jax.random.key(0), (64, 3))
    params = actor.init(jax.random.key(1), obs)
    for pre_tanh, expected in [(0.0, (-0.5, 1.75)), (30.0, HIGH), (-30.0, LOW), (jnp.arctanh(0.5), (0.25, 2.375))]:
        a = actor.apply(_output_layer(params, pre_tanh), obs)  # low + (tanh + 1) (high - low) / 2
        assert jnp.allclose(a, jnp.array(expected), atol=1e-6), (pre_tanh, a[0])
    a = actor.apply(params, 1e3 * obs)  # large inputs, trained-looking weights: still inside the bounds
    assert bool(jnp.all((a >= jnp.array(LOW)) & (a <= jnp.array(HIGH))))


@pytest.mark.parametrize("layer_norm", [False, True])
def test_layer_norm_makes_the_actor_invariant_to_the_first_layers_scale(layer_norm):
    actor = Actor((16, 16), "relu", 2, LOW, HIGH, layer_norm)
    obs = jax.random.normal(jax.random.key(0), (64, 3))
    params = actor.init(jax.random.key(1), obs)
    a, a_scaled = actor.apply(params, obs), actor.apply(_scale_first_layer(params, 100.0), obs)
    assert bool(jnp.allclose(a_scaled, a, rtol=1e-3, atol=1e-5)) == layer_norm


def test_activations_are_the_named_functions():
    """The same parameters under relu, leaky_relu and tanh: each hidden layer applies its function."""
    obs = jax.random.normal(jax.random.key(0), (32, 3))
    nets = {name: Critic((8,), name) for name in ("relu", "leaky_relu", "tanh")}
    params = nets["relu"].init(jax.random.key(1), obs, obs[:, :2])
    x = jnp.concatenate([obs, obs[:, :2]], axis=-1)
    dense = params["params"]["MLP_0"]
    pre = x @ dense["Dense_0"]["kernel"] + dense["Dense_0"]["bias"]
    assert bool(jnp.any(pre < 0))  # so relu and leaky_relu differ
    for name, fn in {"relu": jax.nn.relu, "leaky_relu": lambda z: jax.nn.leaky_relu(z, 0.01), "tanh": jnp.tanh}.items():
        expected = (fn(pre) @ dense["Dense_1"]["kernel"] + dense["Dense_1"]["bias"])[:, 0]
        assert jnp.allclose(nets[name].apply(params, obs, obs[:, :2]), expected, atol=1e-5), name
