import ddpg_jax
config = ddpg_jax.Config(env="MountainCarContinuous-v0", total_steps=3000, eval_every=500, hidden_sizes=(16, 16),
                         batch_size=32, buffer_size=2000, max_episode_steps=200, eval_episodes=2, learning_starts=200)
sweep = {"ou_theta": [0.15, 0.3]}
seeds = 2
pbt = ddpg_jax.PBT(interval=1000, fraction=0.5, fitness_window=1, seed=0,
                   explore={"ou_theta": ddpg_jax.Perturb(0.05, 1.0), "actor_lr": ddpg_jax.Perturb(1e-5, 1e-2)})
