"""Configurations that tests of several modules run: one compiled program for all of them (the compile cache is keyed
by the program, so the same static fields and population size in two modules compile once)."""

from ddpg_jax import Config

# The unit tests' small MountainCar trainer (tests/test_train.py builds its variants from it).
TINY = Config(
    total_steps=1_000, eval_every=500, hidden_sizes=(16, 16), batch_size=32, buffer_size=1_000,
    learning_starts=64, max_episode_steps=100, eval_episodes=2,
)
# TD3 with random actions throughout and the first update at step 600: its divergence with 4 members, through the
# trainer (tests/test_train.py) and through the command line (tests/test_cli.py).
TD3_LATE = TINY.replace(algorithm="td3", learning_starts=600, random_steps=10_000)
# The command-line tests' small run: 3 chunks of 1,000 steps. tests/test_cli.py's config file is it in slices of 3
# (a test there checks that), as tests/test_checkpoint.py runs it; tests/test_memory.py sizes its chunk.
RUN = Config(
    total_steps=3000, eval_every=1000, hidden_sizes=(16, 16), batch_size=32, buffer_size=2000,
    max_episode_steps=200, eval_episodes=2,
)
