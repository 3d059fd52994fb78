# PPO on the fleet env (one shared policy drives every automated vehicle; not an rl-zoo3 env:
# `python -m tpacc_gym.training.train --algo ppo --env fleet ...` reads this file). n_envs is unused: the
# env has n_roads × slots_per_road slots. 16 roads × 8 slots fit the ~8 AVs of a road at 2 %.
# action_bias and the low log_std_init: docs/training.md, "What the fleet runs taught us".
TPACC-Fleet-v0:
  n_timesteps: !!float 5e6
  policy: 'MlpPolicy'
  n_steps: 32
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  clip_range: 0.1
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"
  env_kwargs:
    n_roads: 16
    slots_per_road: 8
    config:
      preset: 2pct
      max_steps: 600
