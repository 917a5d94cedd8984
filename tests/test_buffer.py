"""The replay buffer: wrap-around, valid-slot sampling, vmap, donation."""

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax import buffer as replay


def _block(start, n, obs_dim=3, act_dim=2):
    ids = jnp.arange(start, start + n, dtype=jnp.float32)
    return replay.Transition(
        obs=jnp.repeat(ids[:, None], obs_dim, 1),
        action=jnp.repeat(ids[:, None], act_dim, 1),
        reward=ids,
        next_obs=jnp.repeat(ids[:, None] + 0.5, obs_dim, 1),
        terminated=(ids % 2).astype(jnp.float32),
    )


def test_add_wraps_around_and_keeps_the_newest():
    state = replay.init(8, 3, 2)
    for start in range(0, 12, 2):  # 12 transitions into 8 slots
        state = replay.add(state, _block(start, 2))
    assert int(state.size) == 8 and int(state.position) == 12 % 8
    # Slots 0..3 were overwritten by transitions 8..11, slots 4..7 still hold 4..7.
    np.testing.assert_array_equal(state.data.reward, [8, 9, 10, 11, 4, 5, 6, 7])
    np.testing.assert_array_equal(state.data.next_obs[:, 0], np.array([8, 9, 10, 11, 4, 5, 6, 7]) + 0.5)


def test_samples_only_filled_slots_under_vmap():
    n_buffers, cap = 16, 64
    states = jax.vmap(lambda _: replay.init(cap, 3, 2))(jnp.arange(n_buffers))
    # Buffer i holds i + 1 transitions, with rewards 1..i+1 (0 marks an empty slot).
    fill = np.arange(1, n_buffers + 1)

    def fill_one(state, count):
        def body(i, s):
            block = _block(0, 1)
            block = block._replace(reward=jnp.where(i < count, i + 1.0, 0.0)[None])
            return jax.lax.cond(i < count, lambda s: replay.add(s, block), lambda s: s, s)

        return jax.lax.fori_loop(0, cap, body, state)

    states = jax.jit(jax.vmap(fill_one))(states, jnp.asarray(fill))
    np.testing.assert_array_equal(states.size, fill)
    batches = jax.jit(jax.vmap(lambda s, k: replay.sample(s, k, 512)))(states, jax.random.split(jax.random.key(0), n_buffers))
    rewards = np.asarray(batches.reward)
    for i, count in enumerate(fill):
        assert rewards[i].min() >= 1 and rewards[i].max() <= count  # never an empty slot
        assert len(np.unique(rewards[i])) == count  # and every filled slot is reachable


def test_sampling_is_uniform():
    state = replay.add(replay.init(10, 3, 2), _block(0, 10))
    batch = replay.sample(state, jax.random.key(0), 100_000)
    counts = np.bincount(np.asarray(batch.reward).astype(int), minlength=10)
    assert np.all(np.abs(counts / 100_000 - 0.1) < 0.005)


def test_add_under_jit_with_donation():
    add = jax.jit(replay.add, donate_argnums=0)
    state = replay.init(6, 3, 2)
    for start in range(0, 9, 3):
        state = add(state, _block(start, 3))
    np.testing.assert_array_equal(state.data.reward, [6, 7, 8, 3, 4, 5])
