"""Population-based training (``ddpg_jax.pbt``): its decisions, its copy on the device, its checks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import Config, make_population, make_train, member_keys
from ddpg_jax.config import SWEEPABLE_FIELDS, ConfigError
from ddpg_jax.pbt import PBT, Perturb, Resample, Schedule, copy_members, exploit_and_explore, explore_value, fitness, validate

CONFIG = Config(total_steps=400, eval_every=100, hidden_sizes=(8, 8), batch_size=16, buffer_size=200, learning_starts=32,
                eval_episodes=1, max_episode_steps=50)
EXPLORE = {"ou_theta": Perturb(low=0.05, high=1.0), "actor_lr": Resample(low=1e-5, high=1e-2, probability=0.5, log=True)}


def hparams_of(n: int) -> dict:
    population = make_population(CONFIG, {"ou_theta": list(np.linspace(0.1, 0.9, n))})
    return {name: np.asarray(getattr(population.hparams, name)) for name in SWEEPABLE_FIELDS}


def test_truncation_selection_replaces_the_bottom_with_copies_of_the_top():
    pbt = PBT(interval=100, explore=EXPLORE, fraction=0.25)
    score = np.array([5.0, 1.0, 7.0, -np.inf, 3.0, 8.0, 2.0, 6.0])  # member 3 diverged
    hp = hparams_of(8)
    decision = exploit_and_explore(np.random.default_rng(0), score, hp, pbt)
    assert sorted(np.flatnonzero(decision.replaced)) == [1, 3]  # the two worst, the diverged one among them
    assert set(decision.parent[[1, 3]]) <= {5, 2}  # each copies one of the two best
    kept = ~decision.replaced
    assert np.array_equal(decision.parent[kept], np.flatnonzero(kept))
    for name in SWEEPABLE_FIELDS:
        assert np.array_equal(decision.hparams[name][kept], hp[name][kept])  # the kept members keep their values
        if name not in EXPLORE:  # a copy takes its parent's other hyperparameters with its state
            assert np.array_equal(decision.hparams[name][[1, 3]], hp[name][decision.parent[[1, 3]]])


def test_explored_values_stay_within_their_bounds():
    rng = np.random.default_rng(1)
    perturb, resample = Perturb(low=0.1, high=0.3, factors=(0.5, 3.0)), Resample(low=1e-4, high=1e-2, probability=0.7, log=True)
    got = np.array([explore_value(rng, v, perturb) for v in rng.uniform(0.0, 1.0, 2000)])
    assert got.dtype == np.float32 and np.all((got >= np.float32(0.1)) & (got <= np.float32(0.3)))
    assert np.any(got == np.float32(0.1)) and np.any(got == np.float32(0.3)) and np.any((got > 0.1) & (got < 0.3))
    got = np.array([explore_value(rng, 1e-3, resample) for _ in range(2000)])
    assert np.all((got >= np.float32(1e-4)) & (got <= np.float32(1e-2)))
    fresh = got[~np.isin(got, np.float32([8e-4, 1.2e-3]))]  # not a perturbation of 1e-3
    assert 0.6 < len(fresh) / len(got) < 0.8  # drawn afresh with probability 0.7 (a few perturbations may coincide)
    assert 0.4 < np.mean(np.log10(fresh) < -3) < 0.6  # log-uniform: half below the middle decade's 1e-3


def test_fraction_zero_changes_nothing():
    hp = hparams_of(6)
    decision = exploit_and_explore(np.random.default_rng(0), np.arange(6.0), hp, PBT(interval=100, explore=EXPLORE, fraction=0.0))
    assert not decision.replaced.any() and np.array_equal(decision.parent, np.arange(6))
    assert all(np.array_equal(decision.hparams[k], hp[k]) for k in hp)


def test_fitness_is_the_mean_of_the_last_evaluations_and_minus_inf_when_diverged():
    returns = np.array([[1.0, 2.0, 3.0], [4.0, np.nan, 6.0], [7.0, 8.0, 9.0]])
    np.testing.assert_array_equal(fitness(returns, 2, np.array([False, False, True])), [2.5, 6.0, -np.inf])
    np.testing.assert_array_equal(fitness(returns, 1, np.zeros(3, bool)), [3.0, 6.0, 9.0])


@pytest.mark.slow
def test_a_replaced_members_state_is_its_parents_leaf_for_leaf():
    trainer = make_train(CONFIG)
    population = make_population(CONFIG, seeds=8)  # the whole runs' program below (8 members)
    state = trainer.init(member_keys(population.seeds), population.hparams)
    state, _ = trainer.chunk(state, population.hparams)  # buffers, optimisers and noise with something in them
    parent = jnp.array([0, 0, 2, 1, 4, 5, 6, 7], jnp.int32)
    children = jnp.array([1, 3], jnp.int32)  # 1 takes 0's state, 3 takes 1's (as it was: every copy reads the old state)
    before = jax.device_get(state.members)
    for copy_buffer in (True, False):
        copied = jax.device_get(jax.jit(copy_members, static_argnums=3)(state.members, children, parent[children], copy_buffer, jnp.int32(100)))
        for member, p in enumerate(np.asarray(parent)):
            take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
            got, want, own = take(copied, member), take(before, p), take(before, member)
            for field in got._fields:
                expected = own if (field == "buffer" and not copy_buffer) or (field == "key" and p == member) else want
                if field == "key" and p != member:  # forked: its own noise from here on, not its parent's replayed
                    assert not np.array_equal(got.key, want.key)
                    continue
                for a, b in zip(jax.tree.leaves(getattr(got, field)), jax.tree.leaves(getattr(expected, field))):
                    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("change, message", [
    (dict(interval=150), "multiple of eval_every"),
    (dict(interval=400), "no exploit step"),
    (dict(fraction=0.6), "fraction must be in"),
    (dict(fraction=0.0), "fraction=0.0 replaces no member"),
    (dict(fitness_window=3), "reaches back past the exploit step before"),
    (dict(fitness_window=0), "fitness_window"),
    (dict(fitness="training"), "pbt.fitness must be one of 'eval', 'train'"),
    (dict(explore={}), "at least one sweepable field"),
    (dict(explore={"hidden_sizes": Perturb(1, 2)}), "static field"),
    (dict(explore={"ou_thetta": Perturb(0.1, 0.2)}), "did you mean 'ou_theta'"),
    (dict(explore={"ou_theta": Perturb(0.5, 0.2)}), "must be below"),
    (dict(explore={"ou_theta": Perturb(0.1, 3.0)}), "is not a valid ou_theta"),
    (dict(explore={"ou_theta": Perturb(0.1, 0.5, factors=())}), "factors"),
    (dict(explore={"ou_max_sigma": Resample(0.0, 1.0, log=True)}), "log=True needs low > 0"),
    (dict(explore={"actor_lr": Resample(1e-5, 1e-2, probability=2.0)}), "probability"),
    (dict(explore={"ou_theta": (0.1, 0.5)}), "must be Perturb"),
])
def test_a_bad_pbt_block_is_one_line(change, message):
    pbt = PBT(**{**dict(interval=200, explore=EXPLORE), **change})
    with pytest.raises(ConfigError, match=message) as info:
        validate(pbt, CONFIG)
    assert "\n" not in str(info.value)


def test_the_block_round_trips_through_json():
    pbt = PBT(interval=200, explore=EXPLORE, fraction=0.5, fitness_window=2, copy_buffer=False, seed=7)
    validate(pbt, CONFIG)
    assert PBT.from_json(pbt.to_json()) == pbt


def test_the_fitness_window_may_reach_back_to_the_exploit_step_before():
    """interval=200, eval_every=100: the last 2 evaluations are all since the last copy (the one at a copy's step is
    the member's from before it, so 3 would count a replaced member's returns)."""
    validate(PBT(interval=200, explore=EXPLORE, fitness_window=2), CONFIG)
    validate(PBT(interval=300, explore=EXPLORE, fitness_window=3), CONFIG.replace(total_steps=700))


def test_an_explored_field_may_also_be_swept():
    """The sweep gives its starting values, PBT changes them from there (a schedule's field may not be swept: there a
    member's value would come from both at once)."""
    validate(PBT(interval=200, explore=EXPLORE), CONFIG, ("ou_theta", "actor_lr", "tau"), 8)


@pytest.mark.parametrize("config, size, change, message", [
    (CONFIG, 8, dict(fraction=0.1), "pbt.fraction=0.1 of the population's 8 members replaces none (floor(0.1 x 8) = 0)"),
    (CONFIG, 1, dict(fraction=0.5), "pbt.fraction=0.5 of the population's 1 members replaces none"),
    (CONFIG.replace(eval_episodes=0), 8, {}, "eval_episodes=0: every member's fitness would be -inf"),
    (CONFIG.replace(members_per_slice=4), 8, {}, "PBT runs over the whole population at once; this population is split into "
     "2 slices of 4 (members_per_slice=4); set members_per_slice to at least 8 or shrink the population"),
    (CONFIG.replace(members_per_slice=3), 8, {}, "split into 3 slices of 3 (members_per_slice=3)"),
])
def test_a_pbt_that_could_never_act_or_would_run_in_slices_is_one_line(config, size, change, message):
    pbt = PBT(**{**dict(interval=200, explore=EXPLORE), **change})
    with pytest.raises(ConfigError) as info:
        validate(pbt, config, (), size)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_run_population_refuses_a_pbt_that_could_never_act_or_would_run_in_slices():
    population = make_population(CONFIG, seeds=8)
    pbt = PBT(interval=200, explore=EXPLORE)
    with pytest.raises(ConfigError, match="eval_episodes=0"):
        driver.run_population(CONFIG.replace(eval_episodes=0), population, pbt=pbt)
    with pytest.raises(ConfigError, match="PBT runs over the whole population at once"):
        driver.run_population(CONFIG.replace(members_per_slice=4), population, pbt=pbt)
    with pytest.raises(ConfigError, match="replaces none"):
        driver.run_population(CONFIG, population, pbt=PBT(interval=200, explore=EXPLORE, fraction=0.1))


def test_a_copy_explores_from_its_parents_values_and_inherits_the_fields_it_does_not_explore():
    """ou_theta explored by a factor of 1 (the explored value is the one it starts from); tau swept, not explored."""
    population = make_population(CONFIG, {"ou_theta": [0.1, 0.2, 0.3, 0.4], "tau": [0.005, 0.02]})
    hp = {name: np.asarray(getattr(population.hparams, name)) for name in SWEEPABLE_FIELDS}
    pbt = PBT(interval=100, fraction=0.25, explore={"ou_theta": Perturb(0.05, 1.0, factors=(1.0,))})
    score = np.array([0.0, 3.0, 1.0, 4.0, 2.0, 6.0, 5.0, 7.0])  # the worst: 0 and 2 (tau 0.005); the best: 7 and 5 (tau 0.02)
    decision = exploit_and_explore(np.random.default_rng(0), score, hp, pbt)
    children = np.flatnonzero(decision.replaced)
    parents = decision.parent[children]
    assert children.tolist() == [0, 2] and set(parents.tolist()) <= {5, 7}
    assert np.all(hp["ou_theta"][children] != hp["ou_theta"][parents]) and np.all(hp["tau"][children] != hp["tau"][parents])
    np.testing.assert_array_equal(decision.hparams["ou_theta"][children], np.float32(hp["ou_theta"][parents]))
    np.testing.assert_array_equal(decision.hparams["tau"][children], np.float32(hp["tau"][parents]))


def test_siblings_copied_from_one_parent_get_keys_of_their_own():
    """Three children of member 0 at one exploit step, and one child at two steps: every key differs."""
    from typing import NamedTuple

    class Members(NamedTuple):
        key: jax.Array
        buffer: jax.Array

    members = Members(key=member_keys(np.arange(4)), buffer=jnp.arange(4.0))
    child, parent = jnp.array([1, 2, 3], jnp.int32), jnp.zeros(3, jnp.int32)
    keys = np.asarray(copy_members(members, child, parent, True, jnp.int32(100)).key)
    later = np.asarray(copy_members(members, child, parent, True, jnp.int32(200)).key)
    distinct = {tuple(k) for k in np.concatenate([keys, later[1:]])}
    assert len(distinct) == 7  # the parent's own key, three siblings' at step 100, three at step 200


def test_each_exploit_step_draws_afresh_and_the_same_step_draws_the_same():
    """The decisions' generator is seeded with the step: two exploit steps draw different values (a resumed run
    redraws one step's exactly)."""
    from ddpg_jax.pbt import change_at

    pbt = PBT(interval=100, fraction=0.25, explore={"actor_lr": Resample(1e-5, 1e-2, probability=1.0, log=True)})
    live = {name: np.float32(v) for name, v in hparams_of(8).items()}
    score = lambda: np.arange(8.0)  # noqa: E731  the same fitness at both steps
    first, second, again = (change_at(step, live, np.arange(8), 0, pbt, None, score) for step in (100, 200, 100))
    assert first.pbt_rows["member"].tolist() == second.pbt_rows["member"].tolist() == [0, 1]
    assert not np.any(first.pbt_rows["actor_lr_after"] == second.pbt_rows["actor_lr_after"])
    for column in first.pbt_rows:
        np.testing.assert_array_equal(first.pbt_rows[column], again.pbt_rows[column])


def test_the_pbt_table_names_parents_by_member_id():
    """What the driver passes: the real members' population ids (here 4 to 7). A row's parent is one of them, not
    its index among them; and pbt.csv's table keeps it."""
    from ddpg_jax import outputs
    from ddpg_jax.pbt import change_at

    pbt = PBT(interval=100, fraction=0.25, explore={"ou_theta": Perturb(0.05, 1.0)})
    live = {name: np.float32(v) for name, v in hparams_of(4).items()}
    change = change_at(100, live, np.arange(4, 8), 0, pbt, None, lambda: np.array([3.0, 0.0, 1.0, 2.0]))
    assert change.pbt_rows["member"].tolist() == [5] and change.pbt_rows["parent"].tolist() == [4]
    table = outputs.pbt_table(change.pbt_rows, make_population(CONFIG, seeds=8))
    assert table["member"].tolist() == [5] and table["parent"].tolist() == [4] and table["seed"].tolist() == [5]


def test_slice_fitness_is_the_mean_of_the_last_evaluations():
    """Evaluations at 4 steps, 2 episodes each (member m's return at step t, episode e: 1000 m + t + e); window 2."""
    from ddpg_jax.hparam_changes import slice_fitness

    rows = [(m, t, e, 1000.0 * m + t + e) for m in (4, 5, 6, 7, 9) for t in (100, 200, 300, 400) for e in (0, 1)]
    evaluations = {c: np.array([r[i] for r in rows]) for i, c in enumerate(("member", "step", "eval_episode", "return"))}
    got = slice_fitness(evaluations, np.arange(4, 8), 2, {6, 9})  # 9 is no member of this slice
    np.testing.assert_array_equal(got, [4350.5, 5350.5, -np.inf, 7350.5])  # steps 300 and 400; 6 diverged


def test_the_schedule_written_is_the_best_members(tmp_path):
    """pbt_schedule.json follows the member with the highest final evaluation (member 2 here; 0 is the worst)."""
    import json
    import types

    from ddpg_jax import outputs

    hp, pbt_rows = synthetic_tables()
    population = make_population(CONFIG, seeds=4)
    final = {0: -5.0, 1: 3.0, 2: 10.0, 3: 1.0}
    evaluations = {"member": np.repeat(np.arange(4), 2), "step": np.tile([100, 200], 4), "eval_episode": np.zeros(8, int),
                   "return": np.array([[0.0, final[m]] for m in range(4)]).reshape(-1), "length": np.full(8, 50),
                   "terminated": np.zeros(8, bool)}
    result = types.SimpleNamespace(hyperparameters=hp, pbt=pbt_rows, evaluations=evaluations, divergence={})
    line = outputs.write_pbt_results(tmp_path, result, population, PBT(interval=100, explore={"ou_theta": Perturb(0.05, 1.0)}), "t")
    written = json.loads((tmp_path / "pbt_schedule.json").read_text())
    assert written["member"] == 2 and written["final_return"] == 10.0 and written["values"]["ou_theta"] == [pytest.approx(0.2)]
    assert "the best member, 2 (final evaluation 10.00)" in line


def synthetic_tables():
    """Four members; at step 100 member 3 copies 0 (theta 0.4 -> 0.5); at 200 member 0 copies 3 (0.5 -> 0.6)
    and member 1 copies 3 (0.5 -> 0.4)."""
    pbt_rows = {"step": np.array([100, 200, 200]), "member": np.array([3, 0, 1]), "parent": np.array([0, 3, 3])}
    hp = {"member": np.array([0, 1, 2, 3, 3, 0, 1]), "step": np.array([0, 0, 0, 0, 100, 200, 200]),
          "ou_theta": np.array([0.4, 0.1, 0.2, 0.3, 0.5, 0.6, 0.4]), "tau": np.full(7, 0.01)}
    return hp, pbt_rows


def test_lineage_traces_every_member_back_to_an_initial_member():
    hp, pbt_rows = synthetic_tables()
    from ddpg_jax.pbt import lineage

    assert lineage(pbt_rows, 0) == [(0, 0), (100, 3), (200, 0)]  # 0 -> copied into 3 at 100 -> copied back into 0 at 200
    assert lineage(pbt_rows, 1) == [(0, 0), (100, 3), (200, 1)]
    assert lineage(pbt_rows, 2) == [(0, 2)]
    for member in range(4):
        assert lineage(pbt_rows, member)[0][0] == 0 and lineage(pbt_rows, member)[0][1] in range(4)


def test_the_schedule_follows_the_lineage():
    hp, pbt_rows = synthetic_tables()
    from ddpg_jax.pbt import member_schedule

    s = member_schedule(hp, pbt_rows, 0, ("ou_theta", "tau"))
    assert s["steps"] == [0, 100, 200]
    np.testing.assert_allclose(s["values"]["ou_theta"], [0.4, 0.5, 0.6])  # 0's values, then 3's copy of them, then 0's again
    assert member_schedule(hp, pbt_rows, 2, ("ou_theta",)) == {"member": 2, "steps": [0], "values": {"ou_theta": [0.2]}}


# --------------------------------------------------------------------------- whole runs (ddpg_jax.driver)
from ddpg_jax import driver, hparam_changes, outputs  # noqa: E402

RUN = CONFIG.replace(total_steps=500)
RUN_PBT = PBT(interval=200, fraction=0.25, explore={"ou_theta": Perturb(0.05, 1.0), "actor_lr": Resample(1e-5, 1e-2, log=True)})


@pytest.fixture(scope="module")
def run_population_of():
    return make_population(RUN, {"ou_theta": [0.1, 0.3]}, seeds=4)  # 8 members: 2 replaced per exploit step


@pytest.fixture(scope="module")
def run_trainer():
    return make_train(RUN)


@pytest.fixture(scope="module")
def plain_run(run_population_of, run_trainer):
    return driver.run_population(RUN, run_population_of, trainer=run_trainer)


@pytest.fixture(scope="module")
def pbt_run(run_population_of, run_trainer):
    return driver.run_population(RUN, run_population_of, trainer=run_trainer, pbt=RUN_PBT)


def same_tables(a, b, tables=("episodes", "evaluations", "losses", "divergence", "hyperparameters", "pbt")):
    for table in tables:
        ta, tb = getattr(a, table), getattr(b, table)
        assert ta.keys() == tb.keys(), table
        for column in ta:
            np.testing.assert_array_equal(ta[column], tb[column], err_msg=f"{table}.{column}")


@pytest.mark.slow
def test_fraction_zero_is_the_run_without_pbt_bit_for_bit(plain_run, run_population_of, run_trainer, monkeypatch):
    """The machinery between chunks changes nothing by itself. (Validation refuses fraction=0, a PBT that never acts:
    let it through here.)"""
    monkeypatch.setattr(hparam_changes.pbt_lib, "validate", lambda *args: None)
    zero = driver.run_population(RUN, run_population_of, trainer=run_trainer, pbt=PBT(interval=200, fraction=0.0, explore=EXPLORE))
    same_tables(plain_run, zero, ("episodes", "evaluations", "losses", "divergence"))
    jax.tree.map(np.testing.assert_array_equal, plain_run.params, zero.params)
    assert zero.pbt["step"].size == 0 and set(zero.hyperparameters["step"].tolist()) == {0}


@pytest.mark.slow
def test_a_pbt_run_copies_the_best_and_keeps_its_values_in_bounds(pbt_run, plain_run, run_population_of):
    rows, hp = pbt_run.pbt, pbt_run.hyperparameters
    assert sorted(set(rows["step"].tolist())) == [200, 400] and rows["step"].size == 4  # 2 of 8 at each exploit step
    for step in (200, 400):
        at = rows["step"] == step
        assert np.all(rows["fitness"][at] <= rows["parent_fitness"][at])  # the worst copy the best
        assert not set(rows["member"][at].tolist()) & set(rows["parent"][at].tolist())
    for name, rule in RUN_PBT.explore.items():
        after = rows[f"{name}_after"]
        assert np.all((after >= np.float32(rule.low)) & (after <= np.float32(rule.high)))
        changed = hp[name][hp["step"] > 0]
        np.testing.assert_array_equal(np.sort(changed), np.sort(after))  # the hyperparameters table holds every new value
    # every member's line goes back to one of the initial members
    from ddpg_jax.pbt import lineage
    for member in range(run_population_of.size):
        line = lineage(rows, member)
        assert line[0][0] == 0 and 0 <= line[0][1] < run_population_of.size
    # until the first exploit step the run is the plain one; after it, the copied members' are not
    before = pbt_run.evaluations["step"] <= 200
    np.testing.assert_array_equal(pbt_run.evaluations["return"][before], plain_run.evaluations["return"][before])
    assert not np.array_equal(pbt_run.evaluations["return"][~before], plain_run.evaluations["return"][~before])


@pytest.mark.slow
def test_a_pbt_run_resumes_bit_for_bit_past_its_exploit_steps(tmp_path, pbt_run, run_population_of, run_trainer):
    """Stopped after the chunk that follows an exploit step (its checkpoint holds the copies and the new values), then resumed."""
    calls = []

    def stop_after_three(step, metrics):
        calls.append(step)
        if len(calls) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        driver.run_population(RUN, run_population_of, trainer=run_trainer, pbt=RUN_PBT, checkpoint_dir=tmp_path,
                              progress_fn=stop_after_three)
    resumed = driver.run_population(RUN, run_population_of, trainer=run_trainer, pbt=RUN_PBT, checkpoint_dir=tmp_path)
    assert resumed.timings["agent_steps_trained"] == 2 * 100 * run_population_of.size  # only chunks 4 and 5 trained again
    same_tables(pbt_run, resumed)
    jax.tree.map(np.testing.assert_array_equal, pbt_run.params, resumed.params)


@pytest.mark.slow
def test_a_second_pbt_run_compiles_neither_the_copy_nor_the_new_values_again(pbt_run, run_population_of, run_trainer):
    """The exploit step's copy is compiled once per process: a benchmark's repeat or a notebook's next run reuses them."""
    compiled = hparam_changes._copy_members._cache_size()
    assert compiled >= 1
    again = driver.run_population(RUN, run_population_of, trainer=run_trainer, pbt=RUN_PBT)
    assert hparam_changes._copy_members._cache_size() == compiled
    same_tables(pbt_run, again)


@pytest.mark.slow
def test_a_replayed_schedule_changes_the_hyperparameters_at_its_steps(plain_run, run_population_of, run_trainer):
    schedule = Schedule(steps=(0, 300), values={"actor_lr": (1e-4, 1e-2), "ou_max_sigma": (0.3, 0.6)})
    result = driver.run_population(RUN, run_population_of, trainer=run_trainer, schedule=schedule)
    hp = result.hyperparameters
    assert sorted(set(hp["step"].tolist())) == [0, 300]
    np.testing.assert_array_equal(hp["actor_lr"][hp["step"] == 300], np.float32(1e-2))
    np.testing.assert_array_equal(hp["ou_max_sigma"][hp["step"] == 300], np.float32(0.6))
    ev, plain = result.evaluations, plain_run.evaluations
    early = ev["step"] <= 300  # the schedule's step-0 values are the config's: the same run until step 300
    np.testing.assert_array_equal(ev["return"][early], plain["return"][early])
    assert not np.array_equal(ev["return"][~early], plain["return"][~early])


@pytest.mark.slow
def test_a_copy_trains_at_its_new_learning_rate_not_its_parents(run_population_of, run_trainer):
    """actor_lr explored x100 at a copy: over the next chunk the child's actor moves several times as far as its
    parent's (Adam's steps grow with the rate: about 10 times here), not about as far, as it would at the parent's rate
    left in its optimiser state."""
    from ddpg_jax.hooks import SliceView
    from ddpg_jax.records import Records, tables

    population, size = run_population_of, run_population_of.size
    hook = hparam_changes.HyperparameterChanges(RUN, population, PBT(interval=100, explore={"actor_lr": Perturb(1e-6, 1.0, factors=(100.0,))}),
                                                None)
    view, records = SliceView(0, np.arange(size), size, population), Records(tables(run_trainer.algorithm.metrics, hook.tables))
    hparams = hook.start_slice(view, population.hparams, records, None)
    state, _ = run_trainer.chunk(run_trainer.init(member_keys(population.seeds), hparams), hparams)  # learning from step 32
    records.add("evaluations", {"member": np.arange(size), "step": np.full(size, 100), "eval_episode": np.zeros(size),
                                "return": np.arange(float(size)), "length": np.ones(size), "terminated": np.zeros(size, bool)})
    state, hparams = hook.between_chunks(view, 100, state, hparams, records, set())  # member i's fitness is i
    children, parents = records.table("pbt")["member"], records.table("pbt")["parent"]
    assert children.tolist() == [0, 1] and set(parents.tolist()) <= {6, 7}
    live = hook.now
    np.testing.assert_allclose(live["actor_lr"][children], 100 * live["actor_lr"][parents], rtol=1e-6)
    before = jax.tree.map(np.array, state.members.agent.actor)
    state, _ = run_trainer.chunk(state, hparams)
    after = jax.tree.map(np.array, state.members.agent.actor)
    moved = np.concatenate([np.abs(a - b).reshape(size, -1) for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(before))],
                           axis=1).mean(axis=1)
    for child, parent in zip(children, parents):
        assert moved[child] > 4 * moved[parent], (moved[child], moved[parent])  # about 10 (at the parent's rate: about 1)


@pytest.mark.slow
def test_a_diverged_member_that_pbt_replaced_competes_again(run_trainer):
    """Members 4-7 diverge in their first chunk (reward_scale 1e30); the first exploit step replaces them with copies of
    0-3 (reward_scale 1 comes with the copy). At the second, their fitness is their returns again, not -inf."""
    population = make_population(RUN, {"reward_scale": [1.0, 1e30]}, seeds=4)
    result = driver.run_population(RUN, population, trainer=run_trainer,
                                   pbt=PBT(interval=200, fraction=0.5, explore={"ou_theta": Perturb(0.05, 1.0)}))
    assert sorted(result.divergence["member"].tolist()) == [4, 5, 6, 7]
    rows = result.pbt
    first, second = rows["step"] == 200, rows["step"] == 400
    assert sorted(rows["member"][first].tolist()) == [4, 5, 6, 7] and np.all(rows["fitness"][first] == -np.inf)
    assert second.sum() == 4 and np.all(np.isfinite(rows["fitness"][second])), rows
    # and the outputs count them again: their evaluations after the copy are kept, none ends training diverged
    divergence = outputs.divergence_table(result.divergence, population, result.pbt)
    assert divergence["replaced_at"].tolist() == [200.0] * 4
    curves = outputs.member_eval_curves(outputs.eval_table(result.evaluations, population), divergence)
    assert curves.loc[[4, 5, 6, 7], [100, 200]].isna().all().all() and curves.loc[[4, 5, 6, 7], 300:].notna().all().all()
    assert outputs.diverged_at_end(divergence).empty and outputs.divergence_warning(divergence, population) is None
    summary = outputs.summarise(outputs.eval_table(result.evaluations, population), outputs.loss_table(result.losses, population),
                                population, None, divergence)
    assert summary["diverged"].tolist() == [0, 0] and summary["seeds_in_mean"].tolist() == [4, 4]


@pytest.mark.slow
def test_a_replaced_member_that_diverges_again_is_recorded_again(run_trainer):
    """Members 4-7 diverge in their first chunk; PBT replaces them at step 200 and resamples their reward_scale into
    [1e30, 1e31], so they diverge again: a second row each, replaced again at 400, and a third after it, which no copy
    answers: they end training diverged, and only then."""
    population = make_population(RUN, {"reward_scale": [1.0, 1e30]}, seeds=4)
    result = driver.run_population(RUN, population, trainer=run_trainer,
                                   pbt=PBT(interval=200, fraction=0.5, explore={"reward_scale": Resample(1e30, 1e31, probability=1.0)}))
    divergence = outputs.divergence_table(result.divergence, population, result.pbt)
    per_member = divergence.groupby("member")["step"].apply(list)
    assert sorted(per_member.index.tolist()) == [4, 5, 6, 7]
    for steps in per_member:  # diverged in (0, 200], again in (200, 400] after the copy at 200, again after 400
        assert len(steps) == 3 and steps[0] <= 200 < steps[1] <= 400 < steps[2] <= 500, steps
    assert divergence["replaced_at"].fillna(-1).tolist() == [200.0, 400.0, -1] * 4
    assert sorted(outputs.diverged_at_end(divergence).index.tolist()) == [4, 5, 6, 7]


@pytest.mark.slow
def test_an_update_takes_its_learning_rates_from_the_hyperparameters_it_is_given():
    """What a schedule or PBT changes is ``HParams``; nothing in an agent's state holds a rate."""
    from ddpg_jax.algorithms import make as make_algorithm
    from ddpg_jax.algorithms.base import Spaces
    from ddpg_jax.buffer import Transition

    batch = Transition(obs=jnp.ones((4, 2)), action=jnp.full((4, 1), 0.5), reward=jnp.ones(4), next_obs=jnp.ones((4, 2)),
                       terminated=jnp.zeros(4))
    for name in ("ddpg", "td3"):
        algorithm = make_algorithm(CONFIG.replace(algorithm=name, policy_delay=1), Spaces(2, 1, (-1.0,), (1.0,)))
        agent = jax.jit(algorithm.init)(jax.random.key(0), CONFIG.hparams())
        update = jax.jit(algorithm.update)  # the rates are traced: both settings run one program
        for actor_lr, critic_lr in [(0.0, 1e-2), (1e-2, 0.0)]:  # a rate of 0 (no Config takes it) leaves its network as it was
            hp = CONFIG.hparams()._replace(actor_lr=jnp.float32(actor_lr), critic_lr=jnp.float32(critic_lr))
            new, _ = update(agent, batch, jax.random.key(1), hp, jnp.int32(0))
            moved = {net: not all(jax.tree.leaves(jax.tree.map(np.array_equal, getattr(new, net), getattr(agent, net))))
                     for net in algorithm.trained}
            assert moved == {algorithm.trained[0]: actor_lr > 0, algorithm.trained[1]: critic_lr > 0}, (name, moved)


# --------------------------------------------------------------------------- the command line
import json  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

PBT_FILE = """\
from ddpg_jax import Config, PBT, Perturb, Resample

config = Config(total_steps=600, eval_every=100, hidden_sizes=(8, 8), batch_size=16, buffer_size=200, learning_starts=32,
                eval_episodes=1, max_episode_steps=50)
sweep = {"ou_theta": [0.1, 0.3]}
seeds = 4
pbt = PBT(interval=200, fraction=0.25, fitness_window=2,
          explore={"ou_theta": Perturb(0.05, 1.0), "actor_lr": Resample(1e-5, 1e-2, probability=0.5, log=True)})
"""
OUTPUT_FILES = ("episodes.csv", "eval.csv", "losses.csv", "summary.csv", "summary.md", "pbt.csv", "hyperparameters.csv",
                "pbt_schedule.json")


def cli(*argv, cwd, **kwargs):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(os.getcwd()), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "ddpg_jax.run", *map(str, argv)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


@pytest.fixture(scope="module")
def pbt_cli_run(tmp_path_factory):
    """The PBT config file run through the command line, uninterrupted."""
    root = tmp_path_factory.mktemp("pbt_cli")
    (root / "pbt_cfg.py").write_text(PBT_FILE)
    proc = cli("pbt_cfg.py", "--out", "whole", "--quiet", cwd=root)
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    return root, root / "whole", out


@pytest.mark.slow
def test_the_command_line_writes_what_pbt_did(pbt_cli_run):
    root, run_dir, stdout = pbt_cli_run
    for name in (*OUTPUT_FILES, "pbt.png"):
        assert (run_dir / name).is_file(), name
    import pandas as pd

    rows = pd.read_csv(run_dir / "pbt.csv")
    assert sorted(rows["step"].unique()) == [200, 400] and len(rows) == 4
    assert {"member", "parent", "seed", "fitness", "ou_theta_before", "ou_theta_after", "actor_lr_after"} <= set(rows.columns)
    schedule = json.loads((run_dir / "pbt_schedule.json").read_text())
    assert schedule["steps"][0] == 0 and set(schedule["values"]) == {"ou_theta", "actor_lr"}
    assert "PBT: 4 copies over 2 exploit steps; the best member" in stdout
    record = json.loads((run_dir / "config.json").read_text())
    assert record["pbt"]["interval"] == 200 and record["pbt"]["explore"]["actor_lr"]["kind"] == "Resample"


@pytest.mark.slow
def test_killed_between_exploit_steps_and_resumed_equals_the_uninterrupted_run(pbt_cli_run):
    """SIGKILL once the checkpoint holds the first exploit step (and before the second), then --resume: the same files."""
    root, whole, _ = pbt_cli_run
    proc = cli("pbt_cfg.py", "--out", "killed", cwd=root)
    for line in proc.stderr:  # one progress line per chunk off a terminal, each after its checkpoint
        if line.startswith("[") and "300/600 env steps" in line:  # chunk 3 done: past the exploit at 200, before 400
            proc.send_signal(signal.SIGKILL)
            break
    proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL
    killed = root / "killed"
    assert not (killed / "summary.csv").exists() and (killed / "checkpoint.npz").exists()
    resume = cli("--resume", "killed", "--quiet", cwd=root)
    _, err = resume.communicate(timeout=900)
    assert resume.returncode == 0, err
    for name in OUTPUT_FILES:
        a, b = (d / name for d in (whole, killed))
        if name == "pbt_schedule.json":
            assert json.loads(a.read_text()) == json.loads(b.read_text())
        else:
            assert a.read_text() == b.read_text(), name


@pytest.mark.slow
def test_a_plain_run_replays_the_best_members_schedule(pbt_cli_run):
    root, whole, _ = pbt_cli_run
    schedule = json.loads((whole / "pbt_schedule.json").read_text())
    text = PBT_FILE.split("sweep =")[0] + f"seeds = 2\nschedule = {str(whole / 'pbt_schedule.json')!r}\n"
    (root / "replay.py").write_text(text)
    proc = cli("replay.py", "--out", "replay", "--quiet", cwd=root)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    import pandas as pd

    hp = pd.read_csv(root / "replay" / "hyperparameters.csv")
    assert sorted(hp["step"].unique()) == schedule["steps"]
    for field, values in schedule["values"].items():
        for step, value in zip(schedule["steps"], values):
            np.testing.assert_allclose(hp[field][hp["step"] == step], value, rtol=1e-6)
    assert not (root / "replay" / "pbt.csv").exists()  # a replay explores nothing


def test_a_pbt_run_the_memory_plan_would_split_into_slices_is_one_error_line(tmp_path, capsys):
    """8 members and room for 4.5 (--memory-limit): PBT cannot run in slices of 4, so nothing is written; and a config
    file's own members_per_slice below the population is refused alike."""
    from ddpg_jax import cli, config_file, memory

    (tmp_path / "pbt_cfg.py").write_text(PBT_FILE)
    config = config_file.load_config_file(tmp_path / "pbt_cfg.py").config
    room = int(4.5 * memory.member_estimate(make_train(config)).total)
    for extra, expected in ((["--memory-limit", str(room)], "this population is split into 2 slices of 4 (members_per_slice=4: "
                                                             "as many members as fit"),
                            (["--set", "members_per_slice=5"], "split into 2 slices of 5 (members_per_slice=5); set members_per_slice "
                                                               "to at least 8")):
        assert cli.main([str(tmp_path / "pbt_cfg.py"), "--out", str(tmp_path / "run"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: PBT runs over the whole population at once") and err.count("\n") == 1, err
        assert expected in err, err
        assert not (tmp_path / "run").exists()


def test_a_bad_pbt_block_in_a_config_file_is_one_error_line(tmp_path):
    (tmp_path / "bad.py").write_text(PBT_FILE.replace("interval=200", "interval=150"))
    proc = cli("bad.py", "--out", "bad", cwd=tmp_path)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2 and err.count("\n") == 1 and err.startswith("error: ") and "multiple of eval_every" in err, err
    assert not (tmp_path / "bad").exists()


# --------------------------------------------------------------------------- tied fields
@pytest.mark.slow
def test_a_tied_field_follows_its_leader_through_every_exploit_step(run_trainer):
    """``tied = {"ou_min_sigma": "ou_max_sigma"}`` (a constant OU sigma) with PBT exploring ou_max_sigma: every member's
    ou_min_sigma equals its ou_max_sigma at every step, and PBT did move them."""
    population = make_population(RUN, {"ou_max_sigma": [0.2, 0.4]}, seeds=4, tied={"ou_min_sigma": "ou_max_sigma"})
    result = driver.run_population(RUN, population, trainer=run_trainer,
                                   pbt=PBT(interval=200, fraction=0.25, explore={"ou_max_sigma": Perturb(0.05, 1.0, factors=(0.5, 2.0))}))
    rows = result.hyperparameters
    np.testing.assert_array_equal(rows["ou_min_sigma"], rows["ou_max_sigma"])
    assert set(np.round(rows["ou_max_sigma"], 4).tolist()) - {0.2, 0.4}, rows  # values beyond the starting two


@pytest.mark.parametrize("block", ["pbt", "schedule"])
def test_exploring_or_scheduling_a_tied_field_is_refused_in_one_line(block):
    population = make_population(RUN, {"ou_max_sigma": [0.2, 0.4]}, seeds=4, tied={"ou_min_sigma": "ou_max_sigma"})
    kwargs = ({"pbt": PBT(interval=200, explore={"ou_min_sigma": Perturb(0.05, 1.0)})} if block == "pbt"
              else {"schedule": Schedule.from_json({"steps": [0, 200], "values": {"ou_min_sigma": [0.3, 0.2]}})})
    with pytest.raises(ConfigError, match="'ou_min_sigma', which is tied to 'ou_max_sigma'.*set 'ou_max_sigma' instead"):
        driver.run_population(RUN, population, **kwargs)


def test_a_copys_best_evaluation_is_its_parents_not_the_maximum_of_its_id():
    """``--actor best``'s in-JAX number: member 1 scored 50 before it was replaced (at step 200) by a copy of member 0,
    whose best then was 30; the copy's best actor is 0's, so 1's best is 30 until it beats it (40 at 300: still
    30 < 40 counts), not 50. A member never copied keeps the maximum of its own evaluations."""
    from ddpg_jax.pbt import best_eval_returns

    per_eval = {(0, 100): 30.0, (0, 200): 20.0, (0, 300): 25.0,
                (1, 100): 50.0, (1, 200): -10.0, (1, 300): 40.0,
                (2, 100): 5.0, (2, 200): 60.0, (2, 300): 1.0}
    copies = {"step": np.array([200]), "member": np.array([1]), "parent": np.array([0])}
    assert best_eval_returns(per_eval, copies) == {0: 30.0, 1: 40.0, 2: 60.0}
    per_eval[(1, 300)] = 10.0  # below the parent's 30 it took with the copy
    assert best_eval_returns(per_eval, copies)[1] == 30.0
    assert best_eval_returns(per_eval, None) == {0: 30.0, 1: 50.0, 2: 60.0}


@pytest.mark.filterwarnings("error::RuntimeWarning")  # a member with no episode there: -inf, not a numpy warning
def test_train_fitness_is_the_mean_return_of_the_training_episodes_that_ended_in_the_window():
    """``PBT(fitness="train")``: episodes that ended in (since, step] count, earlier or later ones do not; a member with
    none there, or diverged, ranks last (-inf). And it needs no in-JAX evaluation."""
    episodes = {"member": np.array([0, 0, 0, 1, 1, 2, 3]), "step": np.array([100, 250, 300, 299, 301, 150, 260]),
                "return": np.array([1000.0, 10.0, 20.0, -5.0, 500.0, 7.0, 3.0])}
    got = hparam_changes.train_fitness(episodes, np.array([0, 1, 2, 3]), since=200, step=300, diverged={3})
    np.testing.assert_array_equal(got, [15.0, -5.0, -np.inf, -np.inf])
    validate(PBT(interval=200, explore=EXPLORE, fitness="train"), CONFIG.replace(eval_episodes=0))
    with pytest.raises(ConfigError, match="eval_episodes=0"):
        validate(PBT(interval=200, explore=EXPLORE), CONFIG.replace(eval_episodes=0))
    assert PBT.from_json(PBT(interval=200, explore=EXPLORE, fitness="train").to_json()).fitness == "train"
    old = PBT(interval=200, explore=EXPLORE).to_json()
    del old["fitness"]  # a config.json or checkpoint written before the field existed
    assert PBT.from_json(old).fitness == "eval"


def test_pbt_with_train_fitness_ranks_by_the_training_episodes_not_the_evaluations(run_population_of, run_trainer):
    """Member i's evaluation says i, its training episodes in the window say -i: ``fitness="train"`` replaces the two
    with the best evaluations (6, 7) by copies of the two best trained (0, 1), and pbt.csv's fitness is -i."""
    from ddpg_jax.hooks import SliceView
    from ddpg_jax.records import Records, tables

    population, size = run_population_of, run_population_of.size
    hook = hparam_changes.HyperparameterChanges(RUN, population, PBT(interval=100, fitness="train",
                                                                     explore={"ou_theta": Perturb(0.05, 1.0)}), None)
    view, records = SliceView(0, np.arange(size), size, population), Records(tables(run_trainer.algorithm.metrics, hook.tables))
    hparams = hook.start_slice(view, population.hparams, records, None)
    state = run_trainer.init(member_keys(population.seeds), hparams)
    records.add("evaluations", {"member": np.arange(size), "step": np.full(size, 100), "eval_episode": np.zeros(size),
                                "return": np.arange(float(size)), "length": np.ones(size), "terminated": np.zeros(size, bool)})
    records.add("episodes", {"member": np.arange(size), "env": np.zeros(size), "step": np.full(size, 50),
                             "return": -np.arange(float(size)), "length": np.full(size, 50), "terminated": np.zeros(size, bool)})
    hook.between_chunks(view, 100, state, hparams, records, set())
    rows = records.table("pbt")
    assert sorted(rows["member"].tolist()) == [6, 7] and set(rows["parent"].tolist()) <= {0, 1}
    np.testing.assert_array_equal(rows["fitness"], -rows["member"].astype(float))
