"""The compiled trainer: shapes, truncation handling, member independence, and learning."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from ddpg_jax import Config, algorithms, make_population, make_train, member_keys
from ddpg_jax.train import first_learning_iteration
from suite_configs import TD3_LATE, TINY

# Configs that two tests each run, so that the compile cache holds one program for both:
TWO_CHUNKS = TINY.replace(total_steps=600, eval_every=300)  # member k alone; one program against the chunk loop; the best actor
WARMUP = TINY.replace(total_steps=200, eval_every=200, random_steps=120, learning_starts=10_000, noise="none")  # warm-up; truncation
SHORT = TINY.replace(total_steps=200, eval_every=100, max_episode_steps=50, learning_starts=50, num_envs=2)  # ties; truncated returns
# Shapes, divergence and update counts: 2 envs, 3 updates per step, random actions throughout (a NaN actor leaves the
# buffer finite), the first chunk without updates.
LATE = TINY.replace(num_envs=2, updates_per_step=3, learning_starts=600, random_steps=10_000)


def _run_chunks(trainer, population, state=None, chunks=None):
    """``chunks`` chunks (all of the run's) from ``state`` (a fresh one); the state after them and each chunk's metrics."""
    state = trainer.init(member_keys(population.seeds), population.hparams) if state is None else state
    metrics = []
    for _ in range(trainer.config.num_chunks if chunks is None else chunks):
        state, m = trainer.chunk(state, population.hparams)
        metrics.append(jax.device_get(m))
    return state, metrics


def test_chunk_shapes_and_episode_log():
    cfg = LATE
    trainer = make_train(cfg)
    pop = make_population(cfg, {"ou_theta": [0.1, 0.2, 0.3, 0.4]}, seeds=1)
    state, metrics = _run_chunks(trainer, pop)
    m = metrics[0]
    assert m.episodes.done.shape == (4, cfg.chunk_iterations, 2)
    assert m.evaluation.episode_return.shape == (4, cfg.eval_episodes)
    # 100-step episodes: every env finishes exactly 2 episodes per 250 iterations... of length 100.
    assert np.all(m.episodes.episode_length[m.episodes.done] == 100)
    assert np.all(m.evaluation.episode_length == 100)
    assert int(state.iteration) == cfg.iterations
    # The buffer holds every transition: 1000 steps over 2 envs fill all 1000 slots.
    assert np.all(np.asarray(state.members.buffer.size) == 1_000)
    assert np.all(np.isfinite(metrics[-1].losses.critic_loss))


def test_divergence_is_found_per_member_from_losses_and_final_parameters():
    """``ChunkMetrics.nonfinite``: the first iteration with a non-finite loss, or the chunk's last for bad parameters.

    Member 2's reward scale of 1e30 overflows its critic loss (inf) at its first update. Member 1's actor has one NaN
    weight: before any update only its parameters tell, at the chunk's end; from its first update its actor loss tells,
    though its actions are random (so its buffer stays finite) and its target actor is still finite, so that update's
    critic loss is finite (it turns NaN only an update later, through the target actor)."""
    cfg = LATE  # chunk 0 (iterations 0-249) does not learn
    trainer = make_train(cfg)
    pop = make_population(cfg, {"reward_scale": [1.0, 1.0, 1e30, 1.0]}, seeds=1)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    actor = jax.tree.map(lambda x: x, state.members.agent.actor)
    actor["params"]["MLP_0"]["Dense_0"]["kernel"] = actor["params"]["MLP_0"]["Dense_0"]["kernel"].at[1, 0, 0].set(jnp.nan)
    state = state._replace(members=state.members._replace(agent=state.members.agent._replace(actor=actor)))
    state, m0 = trainer.chunk(state, pop.hparams)
    assert np.asarray(m0.nonfinite).tolist() == [-1, cfg.chunk_iterations - 1, -1, -1]  # only the parameters tell, at the end
    state, m1 = trainer.chunk(state, pop.hparams)
    first_update = first_learning_iteration(cfg)  # iteration 299 learns: (299 + 1) * 2 envs >= 600
    assert first_update == 299
    assert np.asarray(m1.nonfinite).tolist() == [-1, first_update, first_update, -1]
    losses = jax.tree.map(np.asarray, m1.losses)
    assert np.isfinite(losses.critic_loss[0]) and np.isfinite(losses.actor_loss[0])  # the healthy member
    assert np.isnan(losses.actor_loss[1]) and not np.isfinite(losses.critic_loss[2])


@pytest.mark.slow
def test_td3_divergence_counts_its_actor_loss_only_on_actor_updates():
    """TD3 (one update per step, policy_delay 2): the actor loss between two actor updates is a NaN placeholder.

    A healthy member never diverges; member 1's NaN actor (its actions are random, so the
    buffer stays finite) diverges at the first actor update, one iteration after learning
    starts, and not at the critic-only update before it; member 2's NaN in its second
    critic is seen in the parameters the algorithm names (``critics``, stacked). And the trainer counts TD3's updates:
    the critics' at every step that learns, the actor's at every second."""
    cfg = TD3_LATE
    trainer = make_train(cfg)
    pop = make_population(cfg, {"reward_scale": [1.0, 1.0, 1.0, 1.0]}, seeds=1)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    agent = state.members.agent
    actor = jax.tree.map(lambda x: x, agent.actor)
    actor["params"]["MLP_0"]["Dense_0"]["kernel"] = actor["params"]["MLP_0"]["Dense_0"]["kernel"].at[1, 0, 0].set(jnp.nan)
    critics = jax.tree.map(lambda x: x, agent.critics)
    critics["params"]["MLP_0"]["Dense_0"]["kernel"] = critics["params"]["MLP_0"]["Dense_0"]["kernel"].at[2, 1, 0, 0].set(jnp.nan)
    state = state._replace(members=state.members._replace(agent=agent._replace(actor=actor, critics=critics)))
    state, m0 = trainer.chunk(state, pop.hparams)
    last = cfg.chunk_iterations - 1
    assert np.asarray(m0.nonfinite).tolist() == [-1, last, last, -1]  # no update yet: only the parameters tell
    state, m1 = trainer.chunk(state, pop.hparams)
    first_update = cfg.learning_starts - 1  # critics only (update 1); update 2 (the next iteration) trains the actor
    assert np.asarray(m1.nonfinite).tolist() == [-1, first_update + 1, first_update, -1]
    assert np.isfinite(np.asarray(m1.losses.actor_loss)[0])  # the chunk's mean skips the placeholders
    # Iterations 599..999 update: 401 critic updates, the actor on every second of them; the critics are twins.
    agent = state.members.agent
    assert np.asarray(agent.updates).tolist() == [401] * 4 and np.asarray(agent.actor_opt.count).tolist() == [200] * 4
    assert jax.tree.leaves(agent.critics)[0].shape[:2] == (4, 2)  # [members, twin critics, ...]


@pytest.mark.slow
def test_truncation_stores_the_true_final_observation():
    cfg = WARMUP  # what is stored does not depend on where the actions come from
    trainer = make_train(cfg)
    pop = make_population(cfg, seeds=1)
    state, _ = _run_chunks(trainer, pop)
    data = jax.tree.map(lambda x: np.asarray(x[0]), state.members.buffer.data)
    # Transition 99 is the last of the first episode (truncated at 100 steps): its next_obs
    # continues the trajectory (MountainCar moves at most 0.07 a step), it is not the reset
    # state, and it is not terminal. Transition 100 starts the next episode from a reset.
    assert np.all(data.terminated[:200] == 0)
    assert np.abs(data.next_obs[99, 0] - data.obs[99, 0]) <= 0.07 + 1e-6
    np.testing.assert_allclose(data.obs[1:99], data.next_obs[0:98])
    assert -0.6 <= data.obs[100, 0] <= -0.4 and data.obs[100, 1] == 0.0
    assert not np.allclose(data.next_obs[99], data.obs[100])


@pytest.mark.slow
def test_member_k_equals_member_k_alone():
    """A member's run depends only on its seed and hyperparameters, not on its neighbours."""
    cfg = TWO_CHUNKS
    trainer = make_train(cfg)
    pop = make_population(cfg, {"actor_lr": [1e-4, 1e-3], "tau": [0.01, 0.1]}, seeds=2)
    state_all, metrics_all = _run_chunks(trainer, pop)
    k = 5
    alone = pop.select([k])
    state_one, metrics_one = _run_chunks(trainer, alone)
    # Batched and unbatched matmuls may round differently; 1e-5 over a few hundred updates.
    for a, b in zip(jax.tree.leaves(state_all.members.agent.actor), jax.tree.leaves(state_one.members.agent.actor)):
        np.testing.assert_allclose(np.asarray(a)[k], np.asarray(b)[0], atol=1e-5, rtol=1e-4)
    np.testing.assert_allclose(
        metrics_all[-1].evaluation.episode_return[k], metrics_one[-1].evaluation.episode_return[0], atol=1e-3
    )
    # Different hyperparameters do give different agents.
    w = np.asarray(jax.tree.leaves(state_all.members.agent.actor)[0])
    assert not np.allclose(w[0], w[k])


@pytest.mark.slow
def test_train_in_one_program_equals_chunk_loop():
    cfg = TWO_CHUNKS
    trainer = make_train(cfg)
    pop = make_population(cfg, seeds=1)
    state_loop, metrics_loop = _run_chunks(trainer, pop)
    state_one, metrics_one = trainer.train(member_keys(pop.seeds), pop.hparams)
    for a, b in zip(jax.tree.leaves(state_loop.members.agent), jax.tree.leaves(state_one.members.agent)):
        np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(
        np.stack([m.evaluation.episode_return for m in metrics_loop]), metrics_one.evaluation.episode_return, atol=1e-5
    )


def _actor_of_member_0(state):
    return jax.tree.map(lambda x: np.asarray(x[0]), state.members.agent.actor)  # a host copy: a chunk donates its state


def _stored_and_policy_actions(trainer, actor, state, steps: int):
    """Member 0's first ``steps`` stored actions (from ``state``), and ``actor``'s own actions on the same observations.

    Only meaningful for steps before the first update, with the actor that acted in them.
    """
    data = jax.tree.map(lambda x: np.asarray(x[0, :steps]), state.members.buffer.data)
    return data.action, np.asarray(jax.vmap(trainer.act, in_axes=(None, 0))(actor, data.obs))


def _lag1(x):
    x = x - x.mean()
    return float(np.mean(x[:-1] * x[1:]) / np.mean(x * x))


@pytest.mark.parametrize("noise", ["ou"] + [pytest.param(n, marks=pytest.mark.slow) for n in ("gaussian", "epsilon", "coloured", "none")])
def test_the_trainer_acts_with_its_noise_process(noise, monkeypatch):
    """Stored actions minus the actor's over the 300 steps before the first update: the process's own statistics, and
    resets at episode ends; the chunk then updates on. The actor is a fixed action (an algorithm without networks
    that explores through the trainer's noise, as DDPG does): what is tested is the trainer's, not a network's."""
    monkeypatch.setitem(algorithms.ALGORITHMS, "counter", _counter())
    cfg = TINY.replace(algorithm="counter", noise=noise, total_steps=400, eval_every=400, learning_starts=300, max_episode_steps=100,
                       ou_theta=0.15, ou_max_sigma=0.1, ou_min_sigma=0.1, ou_mu=0.0, gaussian_sigma=0.2, epsilon=0.3)
    trainer = make_train(cfg)
    population = make_population(cfg, seeds=1)
    state = trainer.init(member_keys(population.seeds), population.hparams)
    untrained = _actor_of_member_0(state)
    state, metrics = trainer.chunk(state, population.hparams)
    assert int(state.members.agent.updates[0]) > 0 and np.all(np.isfinite(metrics.losses.step))
    stored, policy = _stored_and_policy_actions(trainer, untrained, state, 300)
    extra = (stored - policy)[:, 0]
    if noise == "none":
        np.testing.assert_allclose(extra, 0.0, atol=1e-6)
    elif noise == "gaussian":  # white, with the configured std
        assert extra.std() == pytest.approx(0.2, rel=0.15) and abs(_lag1(extra)) < 0.2
    elif noise == "epsilon":  # the policy's action, or with probability 0.3 a random one
        assert np.mean(np.abs(extra) < 1e-6) == pytest.approx(0.7, abs=0.08)
    elif noise == "ou":  # x += theta (mu - x) + sigma N: lag-1 autocorrelation 1 - theta within an episode
        assert _lag1(extra) == pytest.approx(0.85, abs=0.12)
    elif noise == "coloured":  # pink: strongly correlated from step to step, unlike white noise
        assert _lag1(extra) > 0.5
    n = state.members.noise
    assert float(n.steps[0, 0]) == 400  # the schedule counts every env step
    assert int(n.episode_step[0, 0]) == 0  # four 100-step episodes: the fourth just ended and reset it
    if noise == "ou":
        np.testing.assert_allclose(np.asarray(n.ou[0, 0]), 0.0)  # reset to mu at the episode end


@pytest.mark.slow
def test_updates_per_step_and_learning_starts_count_the_updates():
    """2 envs, 500 vectorised steps, learning_starts 600: the first update comes at the step that stores transitions
    599 and 600 (step 299, counting from 0), so steps 299..499 update, 3 times each."""
    cfg = LATE
    state, _ = _run_chunks(make_train(cfg), make_population(cfg, {"tau": [0.01, 0.1]}, seeds=2))
    agent = state.members.agent
    assert np.asarray(agent.critic_opt.count).tolist() == np.asarray(agent.actor_opt.count).tolist() == [3 * 201] * 4


@pytest.mark.parametrize("learning_starts, num_envs", [(s, e) for s in (0, 1, 2, 5, 63, 64, 100) for e in (1, 2, 3, 4)])
def test_first_learning_iteration_is_the_first_that_learns(learning_starts, num_envs):
    """The first iteration ``i`` whose steps bring a member to learning_starts: (i + 1) * num_envs >= max(learning_starts, 1)."""
    cfg = TINY.replace(num_envs=num_envs, buffer_size=960, eval_every=960, total_steps=960, learning_starts=learning_starts)
    first = first_learning_iteration(cfg)
    assert (first + 1) * num_envs >= max(learning_starts, 1) and (first == 0 or first * num_envs < max(learning_starts, 1))


class StepProbe(NamedTuple):
    lag: jax.Array  # the shared step minus the member's own count of updates before this one: 0 if they agree
    step: jax.Array


class Counter(NamedTuple):
    actor: jax.Array  # a fixed action: nothing to learn, so the test's programs are the trainer's alone
    updates: jax.Array  # the updates this member has taken


def _counter(explore=None):
    """An algorithm without networks whose update counts itself and reports the shared ``step`` it is given and how far
    that is from the member's own count. Its actor is a fixed action (zero); it explores with ``explore`` (the
    ``Algorithm.explore`` hook), or through the trainer's noise around that action where None."""

    def make(config, spaces):
        def update(agent, batch, key, hp, step):
            probe = StepProbe(lag=(step - agent.updates).astype(jnp.float32), step=step.astype(jnp.float32))
            return agent._replace(updates=agent.updates + 1), probe

        return algorithms.Algorithm(
            init=lambda key, hp: Counter(actor=jnp.zeros(spaces.action_dim, jnp.float32), updates=jnp.zeros((), jnp.int32)),
            update=update, act=lambda actor, obs: actor, metrics=StepProbe, trained=("actor",), optimizer_states={}, targets={},
            explore=explore, finite=lambda agent, metrics, step: jnp.isfinite(metrics.step))

    return make


_counter_at_the_upper_bound = _counter(explore=lambda agent, obs, noise_state, key, hp, noise, low, high: (high, noise_state))


def _counter_config(num_envs: int, learning_starts: int, updates_per_step: int) -> Config:
    """120 env steps per env in two chunks, after 50 random ones."""
    return TINY.replace(algorithm="counter", num_envs=num_envs, total_steps=120 * num_envs, eval_every=60 * num_envs,
                        buffer_size=120 * num_envs, learning_starts=learning_starts, updates_per_step=updates_per_step,
                        random_steps=50, eval_episodes=0)


@pytest.mark.slow
@pytest.mark.parametrize("num_envs, learning_starts, updates_per_step", [(1, 64, 1), (2, 63, 3), (3, 0, 2)])
def test_the_shared_step_is_every_members_own_count_of_updates(monkeypatch, num_envs, learning_starts, updates_per_step):
    """``update``'s unbatched step: the updates every member has taken before this one, whatever learning_starts' offset."""
    monkeypatch.setitem(algorithms.ALGORITHMS, "counter", _counter_at_the_upper_bound)
    cfg = _counter_config(num_envs, learning_starts, updates_per_step)
    state, metrics = _run_chunks(make_train(cfg), make_population(cfg, {"tau": [0.01, 0.1]}, seeds=1))
    first, n = first_learning_iteration(cfg), updates_per_step
    for chunk, m in enumerate(metrics):
        learning = [i for i in range(chunk * 60, (chunk + 1) * 60) if i >= first]
        if not learning:  # no update in the chunk: NaN placeholders
            assert np.all(np.isnan(m.losses.step)) and np.all(np.isnan(m.losses.lag))
            continue
        expected = np.mean([(i - first) * n + j for i in learning for j in range(n)])
        np.testing.assert_array_equal(m.losses.lag, 0.0)
        np.testing.assert_allclose(m.losses.step, expected, rtol=1e-6)
        assert np.asarray(m.nonfinite).tolist() == [-1, -1]
    assert np.asarray(state.members.agent.updates).tolist() == [(120 - first) * n] * 2


@pytest.mark.slow
def test_the_trainer_acts_with_the_algorithms_explore_hook(monkeypatch):
    monkeypatch.setitem(algorithms.ALGORITHMS, "counter", _counter_at_the_upper_bound)
    cfg = _counter_config(num_envs=1, learning_starts=64, updates_per_step=1)  # the shared-step test's first program
    state, _ = _run_chunks(make_train(cfg), make_population(cfg, {"tau": [0.01, 0.1]}, seeds=1))
    actions = np.asarray(state.members.buffer.data.action[0, :, 0])
    assert np.all(actions[50:] == 1.0) and np.all(actions[:50] < 1.0)  # the hook's, after the uniform warm-up
    assert float(state.members.noise.steps[0, 0]) == 0  # the noise process was never sampled


@pytest.mark.slow
def test_the_policy_takes_over_when_random_warmup_ends():
    cfg = WARMUP
    trainer = make_train(cfg)
    state, _ = _run_chunks(trainer, make_population(cfg, seeds=1))
    stored, policy = _stored_and_policy_actions(trainer, _actor_of_member_0(state), state, 200)
    np.testing.assert_allclose(stored[120:], policy[120:], atol=1e-6)  # the actor's own actions from step 120
    assert np.all(np.abs(stored[:120] - policy[:120]) > 1e-4)  # before it, random ones: uniform over the action box
    warmup = stored[:120, 0]
    assert warmup.min() < -0.9 and warmup.max() > 0.9 and abs(warmup.mean()) < 0.15


@pytest.mark.slow  # the quick tier's adapter test is test_brax_adapter_reports_termination_and_truncation_apart
def test_brax_environment_trains_through_the_adapter():
    env, params = envs.make("brax:fast")
    cfg = TINY.replace(total_steps=200, eval_every=100, learning_starts=50)
    trainer = make_train(cfg, env=env, env_params=params.replace(max_steps_in_episode=50))
    _, metrics = _run_chunks(trainer, make_population(cfg, seeds=2))
    assert metrics[-1].evaluation.episode_length.tolist() == [[50, 50], [50, 50]]
    assert np.all(np.isfinite(metrics[-1].losses.critic_loss))


@pytest.mark.slow
def test_learns_mountain_car():
    """Most seeds learn to drive MountainCarContinuous to the flag in 20k steps.

    "Most" is at least 6 of 8 reaching the flag in every eval episode, and at least 5 of 8
    with a deterministic eval return of 85 or more. DDPG's first success on MountainCar
    depends on exploration luck (the report's own observation), and a seed that found the
    flag late is still trimming its energy cost (returns of 85-89.x, short of Gym's 90 for
    "solved") when this CPU budget ends: whether it is past 90 then is decided by float
    rounding (XLA's code generation), not by learning. A broken update, target or buffer
    reaches the flag with none (untrained policies score about -0 to -100).
    """
    cfg = Config(total_steps=20_000, eval_every=5_000, hidden_sizes=(64, 64), eval_episodes=3)
    pop = make_population(cfg, seeds=8)
    _, metrics = _run_chunks(make_train(cfg), pop)
    final = metrics[-1].evaluation.episode_return.mean(axis=1)
    reached = metrics[-1].evaluation.terminated.all(axis=1)
    assert (final >= 85).sum() >= 5, final
    assert reached.sum() >= 6, (final, reached)


class Traces:
    """How many functions JAX traces for jit inside ``with TRACES:`` (JAX's listeners cannot be removed: one for the module)."""

    def __init__(self):
        self.counting, self.count = False, 0
        jax.monitoring.register_event_duration_secs_listener(self._event)

    def _event(self, event, duration, **kwargs):
        self.count += self.counting and event == "/jax/core/compile/jaxpr_trace_duration"

    def __enter__(self):
        self.counting, self.count = True, 0
        return self

    def __exit__(self, *exc):
        self.counting = False


TRACES = Traces()


@pytest.mark.slow
def test_pendulum_improves_clearly():
    """And gymnax's Pendulum, whose reset makes weakly typed state, is traced once: every chunk after the first reuses its program."""
    cfg = Config(
        env="Pendulum-v1", total_steps=10_000, eval_every=2_000, hidden_sizes=(64, 64), noise="gaussian",
        gaussian_sigma=0.3, learning_starts=1_000, random_steps=1_000, eval_episodes=3, actor_lr=1e-3,
    )
    trainer, population = make_train(cfg), make_population(cfg, seeds=4)
    state, first_chunk = trainer.chunk(trainer.init(member_keys(population.seeds), population.hparams), population.hparams)
    with TRACES as traced:
        _, metrics = _run_chunks(trainer, population, state, chunks=cfg.num_chunks - 1)
    assert traced.count == 0
    metrics = [jax.device_get(first_chunk)] + metrics
    first = metrics[0].evaluation.episode_return.mean()
    last = metrics[-1].evaluation.episode_return.mean(axis=1)
    # Random/untrained policies score about -1200 to -1500; swinging up and balancing, about -150 to -400.
    assert np.all(last > -600), (first, last)
    assert last.mean() > first + 400, (first, last)


@pytest.mark.slow
def test_best_actor_is_the_actor_of_the_best_evaluation():
    """Each member keeps the actor of its best mean evaluation (the earliest of equal ones)."""
    cfg = TWO_CHUNKS.replace(total_steps=1_800)  # six chunks of member k's program (8 members)
    trainer = make_train(cfg)
    pop = make_population(cfg, seeds=8)
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    assert np.all(np.asarray(state.members.best_eval_return) == -np.inf)
    actors, means = [], []
    for _ in range(cfg.num_chunks):
        state, m = trainer.chunk(state, pop.hparams)
        actors.append(jax.device_get(state.members.agent.actor))
        means.append(np.asarray(m.evaluation.episode_return).mean(axis=1))
    means = np.stack(means)  # [chunks, P]
    best = means.argmax(axis=0)
    assert np.any(best != cfg.num_chunks - 1), "no member's best came before its last evaluation; pick other seeds"
    np.testing.assert_allclose(np.asarray(state.members.best_eval_return), means.max(axis=0), rtol=1e-6)
    kept = jax.device_get(state.members.best_actor)
    for p in range(pop.size):
        want = jax.tree.map(lambda x: x[p], actors[best[p]])
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(a[p], b), kept, want)


@pytest.mark.slow
def test_best_actor_is_kept_when_an_evaluation_only_ties_the_best():
    """The same first chunk twice (it is a function of the state): the second time with the best return so far set to
    what its evaluation gives (member 0: a tie, which keeps the earlier actor) or just below it (member 1: the new actor)."""
    cfg = SHORT
    trainer = make_train(cfg)
    pop = make_population(cfg, seeds=2)
    keys = member_keys(pop.seeds)
    state, m = trainer.chunk(trainer.init(keys, pop.hparams), pop.hparams)
    value = np.array(state.members.best_eval_return)  # the chunk's mean evaluation return (the first one: max with -inf)
    np.testing.assert_allclose(value, np.asarray(m.evaluation.episode_return).mean(axis=1), rtol=1e-6)
    trained = jax.tree.map(np.array, state.members.agent.actor)
    fresh = trainer.init(keys, pop.hparams)
    earlier = jax.tree.map(jnp.zeros_like, fresh.members.best_actor)  # stands for an earlier evaluation's actor
    best = jnp.asarray([value[0], np.nextafter(value[1], np.float32(-np.inf))], jnp.float32)
    fresh = fresh._replace(members=fresh.members._replace(best_actor=earlier, best_eval_return=best))
    again, m_again = trainer.chunk(fresh, pop.hparams)
    np.testing.assert_array_equal(np.asarray(m_again.evaluation.episode_return), np.asarray(m.evaluation.episode_return))
    for kept, new in zip(jax.tree.leaves(jax.device_get(again.members.best_actor)), jax.tree.leaves(trained)):
        np.testing.assert_array_equal(kept[0], 0.0)
        np.testing.assert_array_equal(kept[1], new[1])
    np.testing.assert_array_equal(np.asarray(again.members.best_eval_return), value)


@pytest.mark.slow
def test_a_truncated_episode_starts_its_return_afresh():
    """50-step episodes, ended by the time limit only (MountainCar's car never gets up the hill in 50 steps): a chunk of
    100 steps ends at a truncation, which leaves every running return and length at 0."""
    cfg = SHORT
    trainer = make_train(cfg)
    pop = make_population(cfg, seeds=2)
    state, m = trainer.chunk(trainer.init(member_keys(pop.seeds), pop.hparams), pop.hparams)
    ep = jax.device_get(m.episodes)
    assert ep.done.sum() == 2 * 2 * 1 and not ep.terminated[ep.done].any()  # 2 members x 2 envs x 1 episode (50 iterations)
    np.testing.assert_array_equal(np.asarray(state.members.episode_return), 0.0)
    np.testing.assert_array_equal(np.asarray(state.members.episode_length), 0)


def test_brax_adapter_reports_termination_and_truncation_apart():
    """A Brax env whose own ``done`` fires at its 3rd step: terminated there; the time limit (5) truncates."""
    from brax.envs.base import State

    from envs.brax_adapter import BraxToGymnax

    class CountToThree:
        observation_size, action_size = 1, 1

        def reset(self, rng):
            return State(pipeline_state=None, obs=jnp.zeros(1), reward=jnp.float32(0), done=jnp.float32(0))

        def step(self, state, action):
            obs = state.obs + 1.0
            return state.replace(obs=obs, reward=jnp.float32(1), done=(obs[0] >= 3).astype(jnp.float32))

    env = BraxToGymnax(CountToThree(), max_steps_in_episode=5)
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    flags = []
    for i in range(3):
        obs, state, reward, terminated, truncated, info = env.step(jax.random.key(i), state, jnp.zeros(1), params)
        flags.append((bool(terminated), bool(truncated), float(info["final_observation"][0]), float(obs[0])))
    assert flags == [(False, False, 1.0, 1.0), (False, False, 2.0, 2.0), (True, False, 3.0, 0.0)]  # reset after done

    short_limit = params.replace(max_steps_in_episode=2)  # now the time limit comes first
    _, state = env.reset(jax.random.key(0), short_limit)
    for i in range(2):
        obs, state, _, terminated, truncated, info = env.step(jax.random.key(i), state, jnp.zeros(1), short_limit)
    assert (bool(terminated), bool(truncated), float(info["final_observation"][0]), float(obs[0])) == (False, True, 2.0, 0.0)
