import ddpg_jax
config = ddpg_jax.Config(env="Pendulum-v1", algorithm="td3", total_steps=3000, eval_every=1000, hidden_sizes=(16, 16),
                         batch_size=32, buffer_size=2000, eval_episodes=2, learning_starts=200)
sweep = {"critic_lr": [1e-3, 3e-3]}
seeds = 2
