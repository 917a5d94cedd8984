"""The report's hand search over OU theta and sigma on the Swimmer, done by PBT (Fig. 10's setting).

Fig. 10 (fig10_swimmer_theta_sigma.py) compares six fixed arms, theta {0.15, 0.25} x sigma
{0.3, 0.6, 0.9}, over 100 episodes. Here 18 members start from Table I's theta 0.25 and
sigma 0.3 and PBT explores theta, sigma (max and min each on its own, from equal starts) and both
learning rates every 10,000 steps: the same agent-steps as Fig. 10's grid at 3 seeds an arm
(18 members, 100k steps each). Compare the best member of each on Gymnasium
(``experiments/README.md`` runs both three times, with other seeds):

    python -m ddpg_jax.run experiments/fig10_swimmer_theta_sigma.py --seeds 3 --set hidden_sizes=64,64
    python -m ddpg_jax.run experiments/pbt_swimmer.py --set hidden_sizes=64,64
"""

from ddpg_jax import PBT, Config, Perturb

config = Config(env="Swimmer-v5", total_steps=100_000, eval_every=10_000, eval_episodes=3)
seeds = 18
name = "pbt_swimmer"
pbt = PBT(interval=10_000, fraction=0.25, fitness_window=1, copy_buffer=True, seed=0, explore={
    "ou_theta": Perturb(0.05, 1.0),
    "ou_max_sigma": Perturb(0.05, 1.5),
    "ou_min_sigma": Perturb(0.05, 1.5),
    "actor_lr": Perturb(1e-5, 1e-2),
    "critic_lr": Perturb(1e-5, 1e-2),
})
