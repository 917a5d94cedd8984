"""The compiled trainer: rollout, noise, replay and the algorithm's updates in one ``lax.scan``.

Words used throughout (one name per idea):

* **env step**: one step of one environment; ``total_steps`` and ``eval_every`` count them
  per member (over its ``num_envs`` environments);
* **iteration**: one vectorised step of a member, ``num_envs`` env steps at once, then its
  updates; ``TrainState.iteration`` counts them, shared by all members;
* **update**: one gradient step of the algorithm on one minibatch (``updates_per_step`` per
  iteration once learning starts); ``step``, the argument of ``Algorithm.update``, counts them;
* **chunk**: ``eval_every`` env steps of every member and one evaluation: one call of
  ``Trainer.chunk``, the unit in which anything leaves the device;
* **slice**: the members trained together, one compiled population (:mod:`ddpg_jax.slicing`);
* **agent-steps**: env steps summed over members, the population's throughput.

``make_train(config)`` fixes everything static at trace time and returns a
:class:`Trainer` whose functions are pure and jit-compiled. Every function works on a
*population*: arrays with a leading member axis, one entry per independent agent, each
with its own seed and its own :class:`~ddpg_jax.config.HParams`.

One training iteration of one member, read top to bottom in ``member_step``:

1. act: the algorithm's exploration (by default ``mu(s)`` plus the noise, clipped; uniform random during warm-up);
2. step the member's ``num_envs`` environments (auto-reset on done);
3. store ``(s, a, r, s', terminated)`` with the true final ``s'`` at a truncation;
4. reset the noise of environments whose episode ended;
5. after ``learning_starts``, ``updates_per_step`` updates on uniform minibatches.

The updates are ``config.algorithm``'s (:mod:`ddpg_jax.algorithms`): the trainer only
calls its ``init``, ``explore_action``, ``update``, ``finite`` and ``act``, and keeps a
copy of its ``actor`` network. Each update gets the population's shared update count
(``step``, unbatched), so that an algorithm's schedule on it is a real branch too.

``chunk`` scans ``eval_every // num_envs`` iterations with the population vmapped
*inside* the scan body (the iteration counter stays unbatched, so the warm-up branches
remain real ``lax.cond``s), then runs a deterministic evaluation. ``train`` scans all
chunks in one program; drivers that show progress or checkpoint call ``chunk`` in a
host loop instead, which leaves the device once per chunk, never per step.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

import envs
from ddpg_jax import algorithms
from ddpg_jax import buffer as replay
from ddpg_jax.config import Config, HParams
from ddpg_jax.noise import NoiseProcess, NoiseState, make_noise


class MemberState(NamedTuple):
    """Everything one agent carries from step to step."""

    agent: Any  # the algorithm's AgentState (params, optimiser states, ...)
    buffer: replay.BufferState
    noise: NoiseState  # leading [num_envs]
    env_state: Any  # leading [num_envs]
    obs: jax.Array  # [num_envs, obs_dim]
    episode_return: jax.Array  # [num_envs] return of the running episode so far
    episode_length: jax.Array  # [num_envs]
    key: jax.Array
    # The actor network at its best in-JAX evaluation so far (mean over eval_episodes),
    # kept because DDPG can lose a solved policy later in training (the report's Fig. 9).
    best_actor: Any
    best_eval_return: jax.Array  # () -inf before the first evaluation


class TrainState(NamedTuple):
    """A population in training: every member's state, and the shared iteration count."""

    members: MemberState  # leading [P]
    iteration: jax.Array  # () vectorised environment steps done, the same for all members


class EpisodeLog(NamedTuple):
    """Per iteration and environment; the values are meaningful where ``done``."""

    done: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    terminated: jax.Array


class EvalResult(NamedTuple):
    episode_return: jax.Array  # [eval_episodes]
    episode_length: jax.Array
    terminated: jax.Array


class ChunkMetrics(NamedTuple):
    episodes: EpisodeLog  # each [P, chunk_iterations, num_envs]
    losses: Any  # the algorithm's UpdateMetrics, each [P]: means over the chunk's updates (NaN before learning)
    evaluation: EvalResult  # each [P, eval_episodes], at the end of the chunk
    # [P] int32: the first iteration of the chunk whose update had a non-finite loss, or the
    # chunk's last iteration if only the parameters at its end are non-finite; -1: all finite.
    nonfinite: jax.Array


class Trainer(NamedTuple):
    """The compiled functions of one static configuration."""

    config: Config
    init: Callable  # (keys [P], HParams [P]) -> TrainState
    chunk: Callable  # (TrainState, HParams [P]) -> (TrainState, ChunkMetrics); donates the state
    train: Callable  # (keys [P], HParams [P]) -> (TrainState, ChunkMetrics stacked [num_chunks, ...])
    act: Callable  # (actor params, obs) -> deterministic action
    env: Any
    env_params: Any
    algorithm: algorithms.Algorithm  # its init, update and act, metrics type and which state fields are which networks
    spaces: algorithms.Spaces  # the observation and action dims and the action bounds the algorithm was built for
    unjitted: "PopulationFunctions"  # init/chunk/train before jit, for wrappers such as shard_map


class PopulationFunctions(NamedTuple):
    init: Callable
    chunk: Callable
    train: Callable


class Parts(NamedTuple):
    """What :func:`make_train` fixes at trace time, for the functions of one member and of the population below."""

    config: Config
    env: Any
    env_params: Any
    algorithm: algorithms.Algorithm
    noise: NoiseProcess
    low: jax.Array  # [action_dim] action bounds
    high: jax.Array
    obs_dim: int
    action_dim: int
    episode_steps: int  # the environment's episode length cap: an evaluation's scan length
    learning_from: int  # the first iteration that updates (first_learning_iteration)


def make_train(config: Config, env=None, env_params=None) -> Trainer:
    """Build the trainer for ``config``; ``env`` overrides ``config.env`` with any gymnax env."""
    if env is None:
        env, env_params = envs.make(config.env, max_episode_steps=config.max_episode_steps, physics=config.physics)
    elif env_params is None:
        env_params = env.default_params
    obs_dim = int(env.observation_space(env_params).shape[0])
    space = env.action_space(env_params)
    action_dim = int(space.shape[0])
    low = jnp.broadcast_to(jnp.asarray(space.low, jnp.float32), (action_dim,))
    high = jnp.broadcast_to(jnp.asarray(space.high, jnp.float32), (action_dim,))
    episode_steps = int(env_params.max_steps_in_episode)
    spaces = algorithms.Spaces(obs_dim, action_dim, tuple(map(float, low)), tuple(map(float, high)))
    algorithm = algorithms.make(config, spaces)
    noise = make_noise(config.noise, action_dim, episode_steps, config.num_envs)
    parts = Parts(config, env, env_params, algorithm, noise, low, high, obs_dim, action_dim, episode_steps,
                  first_learning_iteration(config))
    init, chunk, train = (functools.partial(f, parts) for f in (init_population, train_chunk, train_all))
    return Trainer(
        config=config,
        init=jax.jit(init),
        chunk=jax.jit(chunk, donate_argnums=0),
        train=jax.jit(train),
        act=jax.jit(algorithm.act),
        env=env,
        env_params=env_params,
        algorithm=algorithm,
        spaces=spaces,
        unjitted=PopulationFunctions(init, chunk, train),
    )


# ------------------------------------------------------------------ one member
def _actor(parts: Parts, agent):
    return getattr(agent, parts.algorithm.actor)


def _reset_envs(parts: Parts, key):
    return jax.vmap(parts.env.reset, in_axes=(0, None))(jax.random.split(key, parts.config.num_envs), parts.env_params)


def _step_envs(parts: Parts, key, env_state, action):
    keys = jax.random.split(key, parts.config.num_envs)
    return jax.vmap(parts.env.step, in_axes=(0, 0, 0, None))(keys, env_state, action, parts.env_params)


def init_member(parts: Parts, key: jax.Array, hp: HParams) -> MemberState:
    """One member's fresh state: its agent, an empty buffer, its noise, its environments reset."""
    n_envs = parts.config.num_envs
    key, k_agent, k_env, k_noise = jax.random.split(key, 4)
    obs, env_state = _reset_envs(parts, k_env)
    agent = parts.algorithm.init(k_agent, hp)
    return MemberState(
        agent=agent,
        buffer=replay.init(parts.config.buffer_size, parts.obs_dim, parts.action_dim),
        noise=jax.vmap(parts.noise.init, in_axes=(0, None))(jax.random.split(k_noise, n_envs), hp),
        env_state=env_state,
        obs=obs.astype(jnp.float32),
        episode_return=jnp.zeros((n_envs,), jnp.float32),
        episode_length=jnp.zeros((n_envs,), jnp.int32),
        key=key,
        best_actor=_actor(parts, agent),
        best_eval_return=jnp.float32(-jnp.inf),
    )


def _learn(parts: Parts, agent, buffer: replay.BufferState, key: jax.Array, hp: HParams, iteration: jax.Array):
    """The iteration's ``updates_per_step`` updates: ``(agent, the updates' mean metrics, whether every one stayed finite)``."""
    n, algorithm = parts.config.updates_per_step, parts.algorithm

    def checked_update(agent, xs):
        k_sample, k_update, j = xs
        step = (iteration - parts.learning_from) * n + j  # the population's shared update count: unbatched, as iteration is
        agent, metrics = algorithm.update(agent, replay.sample(buffer, k_sample, parts.config.batch_size), k_update, hp, step)
        return agent, (metrics, algorithm.finite(agent, metrics, step))

    keys = jax.random.split(key, 2 * n)  # the first n draw the minibatches, the next n go to the updates
    agent, (metrics, finite) = jax.lax.scan(checked_update, agent, (keys[:n], keys[n:], jnp.arange(n, dtype=jnp.int32)))
    # NaN: an update that leaves a part alone (TD3's actor); finite: every update stayed so (see Algorithm.finite)
    return agent, jax.tree.map(jnp.nanmean, metrics), jnp.all(finite)


def _skip_learning(parts: Parts, agent, buffer, key, hp, iteration):
    nan = jnp.float32(jnp.nan)  # placeholders: no update, so nothing to diverge
    return agent, parts.algorithm.metrics(*(nan for _ in parts.algorithm.metrics._fields)), jnp.bool_(True)


def member_step(parts: Parts, m: MemberState, hp: HParams, iteration: jax.Array):
    """One iteration of one member: act, step its environments, store, reset noise where episodes ended, learn."""
    config, n_envs = parts.config, parts.config.num_envs
    key, k_random, k_noise, k_env, k_reset, k_learn = jax.random.split(m.key, 6)
    steps_before = iteration * n_envs  # this member's environment steps so far

    # 1. act: the algorithm's exploration in each environment
    def explore(obs, noise_state, k):
        return parts.algorithm.explore_action(m.agent, obs, noise_state, k, hp, parts.noise, parts.low, parts.high)

    noisy_action, noise_state = jax.vmap(explore)(m.obs, m.noise, jax.random.split(k_noise, n_envs))
    random_action = jax.random.uniform(k_random, (n_envs, parts.action_dim), minval=parts.low, maxval=parts.high)
    action = jnp.where(steps_before < config.random_steps, random_action, noisy_action)

    # 2. step the environments (gymnax auto-resets on done)
    next_obs, env_state, reward, terminated, truncated, info = _step_envs(parts, k_env, m.env_state, action)
    reward = reward.astype(jnp.float32)
    done = terminated | truncated

    # 3. store, with the true successor even when the env was reset
    final_obs = info["final_observation"].astype(jnp.float32)
    buffer = replay.add(m.buffer, replay.Transition(m.obs, action, reward, final_obs, terminated.astype(jnp.float32)))

    # 4. episode bookkeeping and noise resets
    episode_return = m.episode_return + reward
    episode_length = m.episode_length + 1
    log = EpisodeLog(done, episode_return, episode_length, terminated)
    fresh_noise = jax.vmap(parts.noise.reset, in_axes=(0, 0, None))(noise_state, jax.random.split(k_reset, n_envs), hp)
    noise_state = jax.tree.map(
        lambda fresh, cur: jnp.where(done.reshape((-1,) + (1,) * (cur.ndim - 1)), fresh, cur), fresh_noise, noise_state
    )

    # 5. learn (the predicate is unbatched: a real branch, not a select)
    learn, skip = functools.partial(_learn, parts), functools.partial(_skip_learning, parts)
    agent, metrics, finite = jax.lax.cond(iteration >= parts.learning_from, learn, skip, m.agent, buffer, k_learn, hp, iteration)

    m = m._replace(
        agent=agent,
        buffer=buffer,
        noise=noise_state,
        env_state=env_state,
        obs=next_obs.astype(jnp.float32),
        episode_return=jnp.where(done, 0.0, episode_return),
        episode_length=jnp.where(done, 0, episode_length),
        key=key,
    )
    return m, (log, metrics, finite)


def evaluate_member(parts: Parts, m: MemberState) -> tuple[MemberState, EvalResult]:
    """``eval_episodes`` noise-free episodes from fresh resets, run to their end; the best actor kept."""
    env, env_params, n = parts.env, parts.env_params, parts.config.eval_episodes
    key, k_reset, k_steps = jax.random.split(m.key, 3)
    obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), env_params)

    def body(carry, k):
        obs, env_state, ret, length, alive, terminated = carry
        action = jax.vmap(parts.algorithm.act, in_axes=(None, 0))(_actor(parts, m.agent), obs.astype(jnp.float32))
        obs, env_state, reward, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, n), env_state, action, env_params
        )
        ret = ret + jnp.where(alive, reward, 0.0)
        length = length + alive.astype(jnp.int32)
        terminated = terminated | (alive & term)
        alive = alive & ~(term | trunc)
        return (obs, env_state, ret, length, alive, terminated), None

    init = (obs, env_state, jnp.zeros(n), jnp.zeros(n, jnp.int32), jnp.ones(n, bool), jnp.zeros(n, bool))
    (_, _, ret, length, _, terminated), _ = jax.lax.scan(body, init, jax.random.split(k_steps, parts.episode_steps))
    mean_return = ret.mean().astype(jnp.float32)
    improved = mean_return > m.best_eval_return  # strict: the earliest of equal evaluations stays
    m = m._replace(
        key=key,
        best_actor=jax.tree.map(lambda new, old: jnp.where(improved, new, old), _actor(parts, m.agent), m.best_actor),
        best_eval_return=jnp.maximum(mean_return, m.best_eval_return),
    )
    return m, EvalResult(ret.astype(jnp.float32), length, terminated)


def first_nonfinite(parts: Parts, finite: jax.Array, iterations: jax.Array, agent) -> jax.Array:
    """``ChunkMetrics.nonfinite``: divergence, found by reductions over what a chunk has anyway.

    ``finite`` [T, P] says, per iteration, whether its updates stayed finite (the
    algorithm's ``finite``: NaN placeholders, before learning starts or for a part an
    update leaves alone, are not divergence); the parameters of the algorithm's
    ``networks`` are checked once, at the end. Each member's answer depends on its own
    values only.
    """
    bad = ~finite  # [T, P]
    nets = jax.tree.leaves([getattr(agent, name) for name in parts.algorithm.networks])
    params_finite = jnp.stack([jnp.isfinite(x.reshape(x.shape[0], -1)).all(axis=1) for x in nets]).all(axis=0)
    first = jnp.where(bad.any(axis=0), jnp.argmax(bad, axis=0), iterations.shape[0] - 1)
    return jnp.where(bad.any(axis=0) | ~params_finite, iterations[first], -1).astype(jnp.int32)


# ------------------------------------------------------------------ the population
def init_population(parts: Parts, keys: jax.Array, hparams: HParams) -> TrainState:
    members = jax.vmap(functools.partial(init_member, parts))(keys, hparams)
    # Strongly typed, as every later chunk's state is: a weakly typed leaf (gymnax's Pendulum resets to some, an
    # algorithm's init may make some) would have the second chunk traced and compiled again.
    members = jax.tree.map(lambda x: jax.lax.convert_element_type(x, x.dtype), members)
    return TrainState(members=members, iteration=jnp.zeros((), jnp.int32))


def train_chunk(parts: Parts, state: TrainState, hparams: HParams) -> tuple[TrainState, ChunkMetrics]:
    """``eval_every`` env steps of every member (the population vmapped inside the scan), then an evaluation."""
    config = parts.config

    def body(members, iteration):
        return jax.vmap(functools.partial(member_step, parts), in_axes=(0, 0, None))(members, hparams, iteration)

    iterations = state.iteration + jnp.arange(config.chunk_iterations, dtype=jnp.int32)
    members, (log, losses, finite) = jax.lax.scan(body, state.members, iterations)
    nonfinite = first_nonfinite(parts, finite, iterations, members.agent)
    if config.eval_episodes:
        members, evaluation = jax.vmap(functools.partial(evaluate_member, parts))(members)
    else:  # no evaluation: empty [P, 0] results keep the metrics' structure
        empty = jnp.zeros((hparams.gamma.shape[0], 0))
        evaluation = EvalResult(empty.astype(jnp.float32), empty.astype(jnp.int32), empty.astype(bool))
    log = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), log)  # [T, P, E] -> [P, T, E]
    losses = jax.tree.map(lambda x: jnp.nanmean(x, axis=0) if x.shape[0] else x, losses)
    new_state = TrainState(members=members, iteration=state.iteration + config.chunk_iterations)
    return new_state, ChunkMetrics(log, losses, evaluation, nonfinite)


def train_all(parts: Parts, keys: jax.Array, hparams: HParams):
    """The whole run as one program: init, then every chunk in a scan."""
    state = init_population(parts, keys, hparams)
    return jax.lax.scan(lambda s, _: train_chunk(parts, s, hparams), state, None, length=parts.config.num_chunks)


def first_learning_iteration(config: Config) -> int:
    """The first iteration that updates: the one whose ``num_envs`` steps bring a member to ``learning_starts``.

    At least the first, which stores one transition per environment before its updates
    sample the buffer. Every iteration from it on updates ``updates_per_step`` times, so
    before iteration ``i`` every member has taken ``(i - first) * updates_per_step`` updates.
    """
    return -(-max(config.learning_starts, 1) // config.num_envs) - 1


def member_keys(seeds) -> jax.Array:
    """One PRNG key per member from its integer seed: a member's run depends on its seed alone."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))
