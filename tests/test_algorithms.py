"""The contract every registered algorithm fills in (``ddpg_jax.algorithms.base.Algorithm``), and the registry."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import Config, ConfigError, algorithms
from ddpg_jax.algorithms import td3
from ddpg_jax.buffer import Transition

ALGORITHMS = sorted(algorithms.ALGORITHMS)
SPACES = algorithms.Spaces(obs_dim=3, action_dim=2, low=(-1.0, -2.0), high=(1.0, 2.0))
BASE = Config(hidden_sizes=(8, 8))
BATCH = Transition(
    obs=jax.random.normal(jax.random.key(1), (16, 3)),
    action=jax.random.uniform(jax.random.key(2), (16, 2), minval=-1, maxval=1),
    reward=jax.random.normal(jax.random.key(3), (16,)),
    next_obs=jax.random.normal(jax.random.key(4), (16, 3)),
    terminated=jnp.zeros((16,)),
)


def _shapes(tree) -> collections.Counter:
    return collections.Counter(tuple(x.shape) for x in jax.tree.leaves(tree))


@pytest.mark.parametrize("name", ALGORITHMS)
def test_the_contract_names_the_states_networks_and_their_optimisers(name):
    """Every name is a field of the state; each target has its online network's shapes; each optimiser state holds its network's."""
    alg = algorithms.make(BASE.replace(algorithm=name), SPACES)
    agent = alg.init(jax.random.key(0), BASE.hparams())
    assert alg.actor in alg.trained
    assert set(alg.optimizer_states) == set(alg.trained)
    assert set(alg.targets.values()) <= set(alg.trained)
    assert set(alg.networks) == set(alg.trained) | set(alg.targets) and set(alg.networks) | set(alg.optimizer_states.values()) <= set(agent._fields)
    for target, online in alg.targets.items():
        assert jax.tree.map(jnp.shape, getattr(agent, target)) == jax.tree.map(jnp.shape, getattr(agent, online))
    for network, opt_field in alg.optimizer_states.items():  # a swapped pair (the actor's Adam for the critic) fails here
        params, opt_state = _shapes(getattr(agent, network)), _shapes(getattr(agent, opt_field))
        assert all(opt_state[shape] >= count for shape, count in params.items()), (network, opt_field)
    action = alg.act(getattr(agent, alg.actor), BATCH.obs)
    assert action.shape == (16, 2) and np.all(np.abs(action) <= np.array(SPACES.high))


@pytest.mark.parametrize("name", ALGORITHMS)
def test_an_update_moves_what_the_contract_says(name):
    """On a step that trains everything (TD3's policy_delay-th), every trained network and optimiser state moves, every target follows."""
    alg = algorithms.make(BASE.replace(algorithm=name), SPACES)
    hp = BASE.hparams()
    agent = jax.jit(alg.init)(jax.random.key(0), hp)  # jitted, as the trainer runs them (one compile, not one per op)
    new, metrics = jax.jit(alg.update)(agent, BATCH, jax.random.key(5), hp, jnp.int32(BASE.policy_delay - 1))
    assert type(metrics) is alg.metrics and bool(alg.finite(new, metrics, jnp.int32(BASE.policy_delay - 1)))
    moved = {field: any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(getattr(agent, field)), jax.tree.leaves(getattr(new, field))))
             for field in agent._fields}
    assert all(moved[f] for f in alg.networks) and all(moved[f] for f in alg.optimizer_states.values())


def test_config_checks_the_algorithm_against_the_registry_as_it_is(monkeypatch):
    with pytest.raises(ConfigError, match=r"algorithm='tdd3': must be one of .*did you mean 'td3'"):
        Config(algorithm="tdd3")
    with pytest.raises(ConfigError, match="must be one of"):
        Config(algorithm="td3-again")
    monkeypatch.setitem(algorithms.ALGORITHMS, "td3-again", td3.make)  # registered from user code: accepted
    assert Config(algorithm="td3-again").algorithm == "td3-again"
