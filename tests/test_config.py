"""Config validation and populations: the static/sweepable contract."""

import numpy as np
import pytest

from ddpg_jax import Config, ConfigError, make_population
from ddpg_jax.config import STATIC_FIELDS, SWEEPABLE_FIELDS


def test_defaults_are_the_reports_table_one():
    c = Config()
    assert (c.actor_lr, c.critic_lr, c.hidden_sizes, c.gamma, c.tau, c.batch_size, c.buffer_size) == (
        1e-4, 1e-3, (256, 256), 0.99, 1e-2, 128, 50_000)
    assert (c.ou_mu, c.ou_theta, c.ou_max_sigma, c.ou_min_sigma, c.ou_decay_period) == (0.1, 0.25, 0.3, 0.3, 100_000)


def test_every_field_is_documented_and_classified():
    import dataclasses

    for f in dataclasses.fields(Config):
        assert f.metadata["doc"], f.name
    assert set(STATIC_FIELDS) | set(SWEEPABLE_FIELDS) == {f.name for f in dataclasses.fields(Config)}
    assert {"ou_theta", "ou_max_sigma", "actor_lr", "critic_lr", "tau", "gamma", "reward_scale"} <= set(SWEEPABLE_FIELDS)
    assert {"hidden_sizes", "batch_size", "buffer_size", "total_steps", "noise", "env"} <= set(STATIC_FIELDS)


@pytest.mark.parametrize("changes, message", [
    ({"ou_theta": 0.0}, "ou_theta"), ({"tau": 1.5}, "tau"), ({"tau": 0.0}, "tau"),
    ({"batch_size": 100, "buffer_size": 50}, "larger than buffer_size"), ({"total_steps": -5}, "total_steps"),
    ({"env": "MountainCar-v9"}, "env"), ({"noise": "uo"}, "did you mean 'ou'"), ({"batch_size": "abc"}, "type int"),
    ({"hidden_sizes": (0, 3)}, "hidden_sizes"), ({"layer_norm": 1}, "type bool"), ({"total_steps": 1000, "eval_every": 300}, "multiple of eval_every"),
])
def test_bad_values_are_refused_with_the_field_named(changes, message):
    with pytest.raises(ConfigError, match=message):
        Config(**changes)


def test_grid_population_layout():
    pop = make_population(Config(), {"ou_theta": [0.1, 0.25], "ou_max_sigma": [0.3, 0.6, 0.9]}, seeds=4, base_seed=10)
    assert pop.size == 24 and len(pop.combinations) == 6
    # Combination-major: member k is combination k // seeds with seed base + k % seeds.
    assert pop.combination.tolist() == [c for c in range(6) for _ in range(4)]
    assert pop.seeds.tolist() == [10, 11, 12, 13] * 6
    np.testing.assert_allclose(pop.hparams.ou_theta[:12], 0.1)
    np.testing.assert_allclose(pop.hparams.ou_max_sigma[:4], 0.3)
    np.testing.assert_allclose(pop.hparams.critic_lr, 1e-3)  # unswept fields keep the config's value


def test_zip_and_tied_populations():
    pop = make_population(Config(), {"ou_theta": [0.1, 0.2], "ou_max_sigma": [0.5, 0.9]}, mode="zip",
                          tied={"ou_min_sigma": "ou_max_sigma"})
    assert [(c["ou_theta"], c["ou_max_sigma"], c["ou_min_sigma"]) for c in pop.combinations] == [(0.1, 0.5, 0.5), (0.2, 0.9, 0.9)]
    np.testing.assert_allclose(pop.hparams.ou_min_sigma, [0.5, 0.9])


@pytest.mark.parametrize("sweep, kwargs, message", [
    ({"batch_size": [64, 128]}, {}, "static field"),
    ({"ou_thetaa": [0.1]}, {}, "did you mean 'ou_theta'"),
    ({"ou_theta": [0.1, -1.0]}, {}, "ou_theta"),
    ({"ou_theta": []}, {}, "non-empty"),
    ({"ou_theta": [0.1], "tau": [0.1, 0.2]}, {"mode": "zip"}, "equal length"),
    ({"ou_min_sigma": [0.1]}, {"tied": {"ou_min_sigma": "ou_max_sigma"}}, "cannot be swept"),
    ({}, {"seeds": 0}, "seeds"),
])
def test_bad_sweeps_are_refused(sweep, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        make_population(Config(), sweep, **kwargs)


@pytest.mark.parametrize("changes, message", [
    ({"ou_mu": float("nan")}, "ou_mu=nan: must be a finite number"),
    ({"critic_lr": float("inf")}, "critic_lr=inf: must be a finite number"),
    ({"reward_scale": 1e39}, "reward_scale=1e+39: overflows float32"),
    ({"ou_mu": -1e39}, "overflows float32"),
    ({"critic_lr": 1e-46}, "must be > 0 in float32"),
    ({"buffer_size": 2**31}, "must fit in int32"),
])
def test_float_fields_must_be_finite_float32(changes, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("+", r"\+")):
        Config(**changes)
    assert Config(reward_scale=3e38, ou_mu=-3e38).reward_scale == 3e38  # large but finite in float32


@pytest.mark.parametrize("kwargs, message", [
    ({"base_seed": 2**32}, "seeds are 32-bit"),
    ({"base_seed": 2**32 - 2, "seeds": 3}, "base_seed \\+ seeds - 1"),
    ({"base_seed": -1}, "base_seed=-1"),
    ({"seeds": 2**31}, "member ids are int32"),
])
def test_seeds_must_be_32_bit_and_populations_int32(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        make_population(Config(), **kwargs)
    assert make_population(Config(), seeds=2, base_seed=2**32 - 2).seeds.tolist() == [2**32 - 2, 2**32 - 1]
