"""Every sweepable field reaches its part, and only it, for every algorithm.

An update test per algorithm field, for every algorithm: one update from the same agent,
minibatch and key, with the field at its base value and changed, and the change shows
exactly where it should (the actor's step scales with ``actor_lr`` and nothing else
does, ...); the exploration fields leave every algorithm's update alone. A noise test per
exploration field: the noisy actions with the field changed differ under the noise
processes that read it and under no other.
"""

from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import Config, algorithms
from ddpg_jax.buffer import Transition
from ddpg_jax.config import SWEEPABLE_FIELDS, HParams
from ddpg_jax.noise import make_noise

ALGORITHMS = sorted(algorithms.ALGORITHMS)
BASE = Config(hidden_sizes=(8, 8), ou_min_sigma=0.1, ou_decay_period=200.0)  # OU sigma decays within the noise test
SPACES = algorithms.Spaces(obs_dim=3, action_dim=2, low=(-1.0, -1.0), high=(1.0, 1.0))

def _own_fields(algorithm: str) -> dict:
    """The config fields an algorithm declares itself (its module's ``FIELDS``)."""
    return getattr(inspect.getmodule(algorithms.ALGORITHMS[algorithm]), "FIELDS", {})


def _critic(algorithm: str) -> str:
    """The field of the critic(s) in an algorithm's state: the trained network after the actor."""
    return algorithms.make(BASE.replace(algorithm=algorithm), SPACES).trained[1]


def _batch(terminated: float = 0.0, reward_scale: float = 1.0) -> Transition:
    k = jax.random.split(jax.random.key(7), 4)
    return Transition(
        obs=jax.random.normal(k[0], (16, 3)),
        action=jax.random.uniform(k[1], (16, 2), minval=-1, maxval=1),
        reward=reward_scale * jax.random.normal(k[2], (16,)),
        next_obs=jax.random.normal(k[3], (16, 3)),
        terminated=jnp.full((16,), terminated),
    )


def _hp(**changes) -> HParams:
    return BASE.replace(**changes).hparams()


_UPDATES = {}


def _update(algorithm: str, hp: HParams, batch: Transition):
    """(agent before, agent after, metrics) of one update; for TD3 one that also steps the actor and targets."""
    if algorithm not in _UPDATES:
        alg = algorithms.make(BASE.replace(algorithm=algorithm), SPACES)
        _UPDATES[algorithm] = (jax.jit(alg.init), jax.jit(alg.update))
    init, update = _UPDATES[algorithm]
    agent = init(jax.random.key(0), hp)
    step = jnp.int32(BASE.policy_delay - 1)  # for TD3 the policy_delay-th update: it moves the actor and the targets too
    new, metrics = update(agent, batch, jax.random.key(1), hp, step)
    return agent, new, metrics


def _step(before, after, part: str):
    return jax.tree.map(lambda a, b: np.asarray(b, np.float64) - np.asarray(a, np.float64), getattr(before, part), getattr(after, part))


def _same(a, b) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _assert_same(a, b):
    assert _same(a, b)


def _assert_scaled(step, base_step, factor):
    for s, b in zip(jax.tree.leaves(step), jax.tree.leaves(base_step)):
        np.testing.assert_allclose(s, factor * b, rtol=1e-4, atol=2e-7)  # float32 rounding of params near 1
    assert any(np.abs(b).max() > 0 for b in jax.tree.leaves(base_step))


def _unchanged_update(algorithm, field, value, batch=None):
    """The update with ``field`` changed equals the base update, bit for bit."""
    batch = _batch() if batch is None else batch
    _, base, base_metrics = _update(algorithm, _hp(), batch)
    _, new, metrics = _update(algorithm, _hp(**{field: value}), batch)
    return _same((base, base_metrics), (new, metrics))


# --------------------------------------------------------------------------- the algorithm's fields
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_actor_lr_scales_the_actors_step_only(algorithm):
    before, base, base_m = _update(algorithm, _hp(), _batch())
    _, new, m = _update(algorithm, _hp(actor_lr=2 * BASE.actor_lr), _batch())
    _assert_scaled(_step(before, new, "actor"), _step(before, base, "actor"), 2.0)  # Adam's step is linear in its rate
    _assert_same(getattr(new, _critic(algorithm)), getattr(base, _critic(algorithm)))
    assert float(m.critic_loss) == float(base_m.critic_loss)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_critic_lr_scales_the_critics_step_only(algorithm):
    before, base, base_m = _update(algorithm, _hp(), _batch())
    _, new, m = _update(algorithm, _hp(critic_lr=2 * BASE.critic_lr), _batch())
    _assert_scaled(_step(before, new, _critic(algorithm)), _step(before, base, _critic(algorithm)), 2.0)
    assert float(m.critic_loss) == float(base_m.critic_loss)  # the loss is taken before the step
    assert int(new.actor_opt.count) == int(base.actor_opt.count)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_tau_moves_the_targets_only(algorithm):
    tau = 0.25
    before, base, _ = _update(algorithm, _hp(), _batch())
    _, new, _ = _update(algorithm, _hp(tau=tau), _batch())
    targets = algorithms.make(BASE.replace(algorithm=algorithm), SPACES).targets
    for target, online in targets.items():
        _assert_same(getattr(new, online), getattr(base, online))
        want = jax.tree.map(lambda o, t: tau * o + (1 - tau) * t, getattr(new, online), getattr(before, target))
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8), getattr(new, target), want)
        assert not _same(getattr(new, target), getattr(base, target))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_gamma_weighs_the_bootstrap_only(algorithm):
    assert _unchanged_update(algorithm, "gamma", 0.5, _batch(terminated=1.0))  # no bootstrap, nothing to discount
    assert not _unchanged_update(algorithm, "gamma", 0.5)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_reward_scale_scales_the_rewards_only(algorithm):
    assert _unchanged_update(algorithm, "reward_scale", 3.0, _batch(reward_scale=0.0))  # zero rewards: nothing to scale
    assert not _unchanged_update(algorithm, "reward_scale", 3.0)


OWN_FIELDS = {  # each algorithm's own sweepable field -> a changed value
    "policy_noise": 0.4, "noise_clip": 0.05, "alpha_lr": 3e-3, "init_alpha": 0.3,
}


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("field", sorted(OWN_FIELDS))
def test_an_algorithms_own_field_changes_its_update_and_no_others(algorithm, field):
    assert _unchanged_update(algorithm, field, OWN_FIELDS[field]) == (field not in _own_fields(algorithm))


def test_td3s_smoothing_fields_act_together():
    assert _unchanged_update("td3", "policy_noise", 0.4, _batch(terminated=1.0))  # no bootstrap: no target action
    _, a, _ = _update("td3", _hp(noise_clip=0.0, policy_noise=0.2), _batch())
    _, b, _ = _update("td3", _hp(noise_clip=0.0, policy_noise=0.4), _batch())
    _assert_same(a, b)  # the noise is clipped to 0: its scale is moot
    _, a, _ = _update("td3", _hp(policy_noise=0.0), _batch())
    _, b, _ = _update("td3", _hp(policy_noise=0.0, noise_clip=0.05), _batch())
    _assert_same(a, b)  # no noise to clip


EXPLORATION = {  # field -> changed value, and the noise processes that read it
    "ou_mu": (0.3, {"ou"}),
    "ou_theta": (0.05, {"ou"}),
    "ou_max_sigma": (0.6, {"ou"}),
    "ou_min_sigma": (0.02, {"ou"}),
    "ou_decay_period": (50.0, {"ou"}),
    "gaussian_sigma": (0.4, {"gaussian", "coloured"}),
    "epsilon": (0.5, {"epsilon"}),
    "colour_beta": (2.0, {"coloured"}),
}
UPDATE_FIELDS = ("actor_lr", "critic_lr", "tau", "gamma", "reward_scale")


def test_every_sweepable_field_has_its_test():
    own = {name for algorithm in ALGORITHMS for name, f in _own_fields(algorithm).items() if f.metadata["sweepable"]}
    assert own == set(OWN_FIELDS)
    assert set(UPDATE_FIELDS) | set(EXPLORATION) | own == set(SWEEPABLE_FIELDS)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("field", sorted(EXPLORATION))
def test_exploration_fields_leave_the_update_alone(algorithm, field):
    assert _unchanged_update(algorithm, field, EXPLORATION[field][0])


# --------------------------------------------------------------------------- the exploration fields, in the noise
@pytest.mark.parametrize("noise", ["ou", "gaussian", "epsilon", "coloured", "none"])
def test_exploration_fields_reach_their_noise_process_only(noise):
    """300 noisy actions (three 100-step episodes) of the same policy action and keys, with each field changed in turn.

    The trainer hands every process the member's whole HParams; the update tests above
    show that no algorithm reads these fields.
    """
    process = make_noise(noise, action_dim=2, episode_length=100)
    low, high = -jnp.ones(2), jnp.ones(2)

    def actions(hp):
        def step(state, t):
            k = jax.random.fold_in(jax.random.key(1), t)
            action, state = process.sample(state, k, hp, jnp.full(2, 0.2), low, high)
            fresh = process.reset(state, jax.random.fold_in(jax.random.key(2), t), hp)
            state = jax.tree.map(lambda a, b: jnp.where(t % 100 == 99, a, b), fresh, state)
            return state, action

        return jax.lax.scan(step, process.init(jax.random.key(0), hp), jnp.arange(300))[1]

    fields = sorted(EXPLORATION)
    members = [_hp()] + [_hp(**{f: EXPLORATION[f][0]}) for f in fields]
    out = np.asarray(jax.jit(jax.vmap(actions))(jax.tree.map(lambda *xs: jnp.stack(xs), *members)))
    for i, field in enumerate(fields, start=1):
        differs = not np.array_equal(out[i], out[0])
        assert differs == (noise in EXPLORATION[field][1]), (field, noise)
