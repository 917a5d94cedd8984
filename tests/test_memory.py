"""Memory planning: a member's estimate against XLA's own accounting, and the slices a budget gives."""


import jax
import pytest

from ddpg_jax import make_population, make_train, member_keys, memory
from suite_configs import RUN, TD3_LATE




@pytest.mark.parametrize("config", [
    pytest.param(RUN, marks=pytest.mark.slow),  # the quick tier checks the plan from an estimate (below), not the compile
    pytest.param(RUN.replace(hidden_sizes=(256, 256), batch_size=128, buffer_size=50_000), marks=pytest.mark.slow),  # Table I's sizes
    pytest.param(RUN.replace(num_envs=4, total_steps=4000, eval_every=2000, hidden_sizes=(64, 64), batch_size=256,
                              buffer_size=20_000, eval_episodes=5, updates_per_step=2), marks=pytest.mark.slow),
    # twin critics: their params, Adam states, gradients and activations (the program of tests/test_train.py's and
    # tests/test_cli.py's TD3 divergence, 4 members)
    pytest.param(TD3_LATE, marks=pytest.mark.slow),
    pytest.param(RUN.replace(algorithm="td3", hidden_sizes=(256, 256), batch_size=128, buffer_size=50_000), marks=pytest.mark.slow),
    # the networks, not the buffer, dominate: an update's gradients and optimiser state are most of the need
    pytest.param(RUN.replace(hidden_sizes=(1024, 1024), batch_size=32, buffer_size=256), marks=pytest.mark.slow),
], ids=["tiny", "table-I-sizes", "4-envs-2-updates", "td3-tiny", "td3-table-I-sizes", "networks-dominate"])
def test_the_estimate_covers_what_the_compiled_chunk_needs(config):
    """XLA's memory analysis of the compiled chunk (arguments + outputs - donated + temporaries), per member of 4.

    The estimate must not be below it (a plan from it would run out of memory), nor far above
    (it would slice populations that fit): at most 1.6 times it. TD3's state comes from its own init (twin critics and
    their Adam state).
    """
    trainer = make_train(config)
    estimate = memory.member_estimate(trainer)
    population = make_population(config, seeds=4)
    shapes = jax.eval_shape(trainer.init, member_keys(population.seeds), population.hparams)
    analysis = trainer.chunk.lower(shapes, population.hparams).compile().memory_analysis()
    compiled = (analysis.argument_size_in_bytes + analysis.output_size_in_bytes - analysis.alias_size_in_bytes
                + analysis.temp_size_in_bytes) / population.size
    assert estimate.state == memory.nbytes(shapes.members) // population.size
    assert compiled <= estimate.total <= 1.6 * compiled, (estimate, compiled)


def test_td3s_estimate_counts_its_second_critic():
    """From shapes alone: TD3's second critic adds its params, its target and its two Adam moments to the state,
    and its gradients, Adam updates and activations to the temporaries."""
    ddpg, td3 = (memory.member_estimate(make_train(RUN.replace(algorithm=a))) for a in ("ddpg", "td3"))
    trainer = make_train(RUN)
    population = make_population(RUN, seeds=1)
    critic = memory.nbytes(jax.eval_shape(trainer.init, member_keys(population.seeds), population.hparams).members.agent.critic)
    assert 4 * critic <= td3.state - ddpg.state <= 4 * critic + 16  # + TD3's update counter
    assert td3.temporaries - ddpg.temporaries >= 3 * critic


ESTIMATE = memory.MemberEstimate(state=600, temporaries=400)


def budget(members: float) -> memory.Budget:
    return memory.Budget(int(members * ESTIMATE.total), "a test")


@pytest.mark.parametrize("members, per_device, devices, requested, chosen, slices", [
    (8, 100, 1, 0, 0, 1),  # fits: one slice, members_per_slice stays 0
    (8, 3.5, 1, 0, 3, 3),  # 3 fit: slices of 3, 3 and 2
    (8, 3.5, 1, 2, 2, 4),  # a request that fits is kept
    (8, 3.5, 1, 5, 3, 3),  # one that does not is lowered
    (10, 2.5, 2, 0, 4, 3),  # 2 per device on 2 devices: slices of 4 split over them
    (5, 3, 2, 0, 0, 1),  # 5 members pad to 6 over 2 devices, 3 each: fits
    (7, 3, 2, 0, 6, 2),  # 7 pad to 8, 4 a device: does not
    (10**6, 1000, 1, 0, 1000, 1000),
])
def test_plan_picks_the_largest_slices_that_fit(members, per_device, devices, requested, chosen, slices):
    plan = memory.plan(members, ESTIMATE, budget(per_device), devices, requested)
    assert (plan.members_per_slice, plan.num_slices) == (chosen, slices)
    padded = -(-plan.slice_size // devices) * devices
    assert padded // devices * ESTIMATE.total <= budget(per_device).per_device  # every device's share fits
    assert f"{members:,} members" in plan.describe() and plan.to_json()["slices"] == slices


def test_plan_refuses_only_when_one_member_does_not_fit():
    assert memory.plan(10, ESTIMATE, budget(1), 1, 0).members_per_slice == 1
    with pytest.raises(memory.DoesNotFit, match=r"one member needs ~1000 B of device memory .* more than the 999 B there is \(a test\)"):
        memory.plan(10, ESTIMATE, memory.Budget(999, "a test"), 1, 0)
    unknown = memory.plan(10, ESTIMATE, None, 1, 3)  # no budget known: as asked
    assert unknown.members_per_slice == 3 and "unknown" in unknown.describe()


def test_sizes_and_budgets():
    assert [memory.parse_size(t) for t in ("1000", "2KiB", "1.5 GB", "80GiB", "1e6")] == [1000, 2048, 1_500_000_000, 80 * 2**30, 10**6]
    for bad in ("", "lots", "12 parsecs", "0", "-5MiB", "nan"):
        with pytest.raises(ValueError):
            memory.parse_size(bad)
    assert memory.device_budget(limit=123456) == memory.Budget(123456, "--memory-limit 120.6 KiB")
    measured = memory.device_budget()  # the CPU: half of the host's available memory
    assert measured is None or 0 < measured.per_device < memory.host_available_memory()
    four = memory.device_budget(jax.devices() * 4)  # CPU devices share the host's memory
    assert measured is None or four.per_device == pytest.approx(measured.per_device / 4, rel=0.05) and "shared by 4" in four.source
