"""Sharding the population over devices: 4 forced host devices, in a subprocess.

``--xla_force_host_platform_device_count`` must be set before jax starts, so each test
runs a small script in a fresh interpreter and the rest of the suite keeps one device.
Every script starts from the same population (``POPULATION``), so that the compile cache
holds one program of each kind for all of them.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest
from conftest import xla_flags

POPULATION = textwrap.dedent(
    """
    from ddpg_jax import Config, make_population
    cfg = Config(total_steps=600, eval_every=200, hidden_sizes=(16, 16), batch_size=32, buffer_size=1000,
                 learning_starts=64, max_episode_steps=100, eval_episodes=2)
    pop = make_population(cfg, {"ou_theta": [0.1, 0.2, 0.3]}, seeds=2)  # 6 members: padded to 8 on 4 devices
    """
)

SCRIPT = POPULATION + textwrap.dedent(
    """
    import json
    import jax, numpy as np
    from ddpg_jax import make_train, member_keys
    from ddpg_jax.sharding import make_mesh, pad_members, padded_size, shard_trainer

    assert jax.device_count() == 4, jax.devices()
    trainer = make_train(cfg)

    # Unsharded reference: the whole population on one device.
    state = trainer.init(member_keys(pop.seeds), pop.hparams)
    for _ in range(cfg.num_chunks):
        state, metrics = trainer.chunk(state, pop.hparams)

    mesh = make_mesh()
    n = padded_size(pop.size, mesh)
    keys, hp = pad_members(member_keys(pop.seeds), n), pad_members(pop.hparams, n)
    sharded = shard_trainer(trainer, mesh)
    s_state = sharded.init(keys, hp)
    for _ in range(cfg.num_chunks):
        s_state, s_metrics = sharded.chunk(s_state, hp)
    devices_used = len({d for leaf in jax.tree.leaves(s_state.members) for d in leaf.devices()})
    diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)[: pop.size])))
               for a, b in zip(jax.tree.leaves(state.members.agent), jax.tree.leaves(s_state.members.agent)))
    eval_diff = float(np.max(np.abs(np.asarray(metrics.evaluation.episode_return)
                                    - np.asarray(s_metrics.evaluation.episode_return)[: pop.size])))
    _, whole = sharded.train(keys, hp)
    whole_diff = float(np.max(np.abs(np.asarray(whole.evaluation.episode_return)[-1, : pop.size]
                                     - np.asarray(metrics.evaluation.episode_return))))
    print(json.dumps(dict(members=pop.size, padded=n, devices_used=devices_used, param_diff=diff,
                          eval_diff=eval_diff, whole_diff=whole_diff)))
    """
)


def _run() -> dict:
    env = dict(os.environ, XLA_FLAGS=xla_flags("--xla_force_host_platform_device_count=4"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_sharded_equals_unsharded_with_padding():
    result = _run()  # 6 members over 4 devices: padded to 8, padding dropped
    assert result["members"] == 6 and result["padded"] == 8
    assert result["devices_used"] == 4
    # Members are independent: the same arithmetic per member, up to float reassociation.
    assert result["param_diff"] < 1e-5
    assert result["eval_diff"] < 1e-3
    assert result["whole_diff"] < 1e-3


RESUME_SCRIPT = POPULATION + textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    from ddpg_jax.driver import run_population

    mode, ckpt_dir = sys.argv[1], sys.argv[2]

    def stop_after_one(step, metrics):
        if metrics["env_steps"] >= 200:
            raise KeyboardInterrupt

    if mode == "interrupt":
        try:
            run_population(cfg, pop, progress_fn=stop_after_one, checkpoint_dir=ckpt_dir)
        except KeyboardInterrupt:
            pass
        print(json.dumps({"devices": jax.device_count()}))
    else:
        result = run_population(cfg, pop, checkpoint_dir=ckpt_dir if mode == "resume" else None)
        print(json.dumps({"devices": jax.device_count(), "eval": result.evaluations["return"].tolist(),
                          "trained": result.timings["agent_steps_trained"],
                          "actor": [float(np.asarray(x).sum()) for x in jax.tree.leaves(result.params["actor"])]}))
    """
)


def _run_resume(mode: str, ckpt_dir: str, devices: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=xla_flags(f"--xla_force_host_platform_device_count={devices}"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", RESUME_SCRIPT, mode, ckpt_dir], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_resume_on_a_different_number_of_devices(tmp_path):
    """Interrupted on 4 devices (6 members padded to 8), resumed on 1: the same results."""
    assert _run_resume("interrupt", str(tmp_path), devices=4)["devices"] == 4
    resumed = _run_resume("resume", str(tmp_path), devices=1)
    straight = _run_resume("straight", str(tmp_path / "unused"), devices=1)
    assert resumed["devices"] == 1
    assert resumed["trained"] == straight["trained"] * 2 // 3  # chunks 2 and 3 of 3: it did not start over
    assert len(resumed["eval"]) == len(straight["eval"]) == 3 * 6 * 2  # chunks x members x episodes
    # Sharded and unsharded arithmetic agree to float rounding, not bit for bit.
    assert max(abs(a - b) for a, b in zip(resumed["eval"], straight["eval"])) < 1e-2
    assert max(abs(a - b) for a, b in zip(resumed["actor"], straight["actor"])) < 1e-3


def test_initialize_distributed_reads_the_environment_and_arguments_win(monkeypatch):
    import jax

    from ddpg_jax import cluster

    seen = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: seen.append(kw))
    monkeypatch.setenv("DDPG_JAX_COORDINATOR", "10.0.0.1:1234")
    monkeypatch.setenv("DDPG_JAX_NUM_PROCESSES", "4")
    monkeypatch.setenv("DDPG_JAX_PROCESS_ID", "2")
    cluster.initialize_distributed()
    cluster.initialize_distributed("10.0.0.9:99", num_processes=2, process_id=0)
    for name in ("DDPG_JAX_COORDINATOR", "DDPG_JAX_NUM_PROCESSES", "DDPG_JAX_PROCESS_ID"):
        monkeypatch.delenv(name)
    cluster.initialize_distributed()  # nothing set: jax detects SLURM / Open MPI / TPU itself
    assert seen == [
        {"coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 2, "initialization_timeout": 150},
        {"coordinator_address": "10.0.0.9:99", "num_processes": 2, "process_id": 0, "initialization_timeout": 150},
        {"coordinator_address": None, "num_processes": None, "process_id": None, "initialization_timeout": 150},
    ]


PBT_SCRIPT = POPULATION + textwrap.dedent(
    """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from ddpg_jax import PBT, Perturb, make_train, member_keys
    from ddpg_jax.driver import run_population
    from ddpg_jax.pbt import copy_members
    from ddpg_jax.sharding import make_mesh, pad_members, padded_size, shard_trainer

    # The copy itself, on a sharded state: members 1 and 6 take 4's and 0's state (other devices' members).
    mesh = make_mesh()
    n = padded_size(pop.size, mesh)
    sharded = shard_trainer(make_train(cfg), mesh)
    hp = pad_members(pop.hparams, n)
    state, _ = sharded.chunk(sharded.init(pad_members(member_keys(pop.seeds), n), hp), hp)
    before = jax.tree.map(np.asarray, state.members)
    child, parent = jnp.array([1, 6], jnp.int32), jnp.array([4, 0], jnp.int32)
    after = jax.jit(copy_members, static_argnums=3)(state.members, child, parent, True, jnp.int32(100))
    same = all(np.array_equal(np.asarray(a)[c], b[p]) for name in ("agent", "buffer", "noise", "obs")
               for a, b in zip(jax.tree.leaves(getattr(after, name)), jax.tree.leaves(getattr(before, name))) for c, p in ((1, 4), (6, 0)))
    kept = all(np.array_equal(np.asarray(a)[k], b[k]) for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(before))
               for k in (0, 2, 3, 4, 5, 7))
    devices = len({d for leaf in jax.tree.leaves(after) for d in leaf.devices()})

    # And a whole PBT run over the 4 devices.
    pbt = PBT(interval=200, fraction=0.34, explore={"ou_theta": Perturb(0.05, 1.0), "actor_lr": Perturb(1e-5, 1e-2)})
    result = run_population(cfg, pop, pbt=pbt)
    print(json.dumps({"devices": jax.device_count(), "copied": bool(same), "kept": bool(kept), "devices_after": devices,
                      "pbt_steps": np.asarray(result.pbt["step"]).tolist(),
                      "finite": bool(np.all(np.isfinite(result.evaluations["return"])))}))
    """
)


@pytest.mark.slow
def test_pbt_copies_members_across_devices():
    """On a population sharded over 4 devices, a copy moves a member's whole state from another device's member and
    leaves every other member as it was, the state still spread over the 4; a PBT run there makes its copies."""
    env = dict(os.environ, XLA_FLAGS=xla_flags("--xla_force_host_platform_device_count=4"), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", PBT_SCRIPT], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 4 and result["devices_after"] == 4
    assert result["copied"] and result["kept"]
    assert result["pbt_steps"] == [200, 200, 400, 400] and result["finite"]
