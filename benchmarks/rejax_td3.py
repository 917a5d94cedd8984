"""rejax's TD3, configured as close to DDPG as it allows (or, with ``--td3``, as TD3), timed like our trainer.

Runs in its own interpreter because rejax needs gymnax 0.0.9 (our package uses gymnax 1.x):
``benchmarks/gpu.py`` starts it with ``PYTHONPATH`` pointing at a separate ``--target``
directory holding rejax, gymnax 0.0.9, distrax and tfp. Prints one JSON line per
population: {"population", "hidden", "agent_steps_per_s", "compile_s"}.

TD3 -> DDPG: policy_delay 1, target_noise 0, exploration noise 0.3 (Gaussian), the same
batch (128) and buffer (50000), learning rate 1e-3, one env per agent, fill_buffer 128.
rejax's TD3 keeps ``num_critics`` critics; we ask for 1 (and fall back to 2 if refused).
``--td3`` keeps TD3 as Fujimoto et al. have it instead: 2 critics, policy_delay 2, target
noise 0.2 clipped at 0.5 (our ``Config(algorithm="td3")``'s defaults), for a comparison of
the same algorithm. Evaluation is pushed to the end (one eval_freq), so the timing is
training only.

    python benchmarks/rejax_td3.py --populations 1,16 --steps 2000 --hidden 64,256 [--td3]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
from rejax import TD3
from rejax.networks import DeterministicPolicy, QNetwork


class TD3Sized(TD3):
    """TD3 whose actor and critic widths can be chosen (rejax fixes them at 64x64)."""

    hidden = (64, 64)

    @classmethod
    def create_agent(cls, config, env, env_params):
        agent = super().create_agent(config, env, env_params)
        action_space = env.action_space(env_params)
        action_dim = int(jnp.prod(jnp.asarray(action_space.shape)))
        agent["actor"] = DeterministicPolicy(
            action_dim, (action_space.low, action_space.high), hidden_layer_sizes=cls.hidden, activation=jax.nn.relu
        )
        agent["critic"] = QNetwork(hidden_layer_sizes=cls.hidden, activation=jax.nn.relu)
        return agent


AS_DDPG = {"policy_delay": 1, "target_noise": 0.0, "target_noise_clip": 0.0}
AS_TD3 = {"policy_delay": 2, "target_noise": 0.2, "target_noise_clip": 0.5}  # Fujimoto et al.'s, and our td3 defaults


def make_algo(steps: int, hidden: tuple, num_critics: int, td3: bool = False):
    TD3Sized.hidden = hidden
    algo = TD3Sized.create(
        env="MountainCarContinuous-v0", total_timesteps=steps, eval_freq=steps, skip_initial_evaluation=True,
        num_envs=1, buffer_size=50_000, fill_buffer=128, batch_size=128, learning_rate=1e-3, gamma=0.99, polyak=0.99,
        exploration_noise=0.3, num_critics=num_critics, **(AS_TD3 if td3 else AS_DDPG),
    )
    return algo


def time_population(steps: int, population: int, hidden: tuple, td3: bool = False) -> dict:
    for num_critics in (2,) if td3 else (1, 2):
        try:
            algo = make_algo(steps, hidden, num_critics, td3)
            train = jax.jit(jax.vmap(algo.train))
            keys = jax.random.split(jax.random.PRNGKey(0), population)
            t = time.perf_counter()
            compiled = train.lower(keys).compile()
            compile_s = time.perf_counter() - t
            break
        except Exception as err:  # rejax may refuse a single critic
            if num_critics == 2:
                raise
            print(json.dumps({"note": f"num_critics=1 refused: {type(err).__name__}: {err}"[:300]}), flush=True)
    jax.block_until_ready(compiled(keys))
    t = time.perf_counter()
    jax.block_until_ready(compiled(keys))
    elapsed = time.perf_counter() - t
    return {"population": population, "hidden": "x".join(map(str, hidden)), "num_critics": num_critics,
            "algorithm": "td3" if td3 else "td3 as ddpg", "agent_steps_per_s": population * steps / elapsed, "compile_s": compile_s}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--populations", default="1,16")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--hidden", default="64,256", help="widths to run, each as a two-layer network")
    parser.add_argument("--td3", action="store_true", help="TD3 as published (policy delay 2, target smoothing), not as DDPG")
    args = parser.parse_args(argv)
    for width in [int(h) for h in args.hidden.split(",")]:
        for p in [int(x) for x in args.populations.split(",")]:
            print(json.dumps(time_population(args.steps, p, (width, width), args.td3)), flush=True)


if __name__ == "__main__":
    main()
