# PPO on TPACC-OnRamp-v0, rl-zoo3 format: `python -m rl_zoo3.train --algo ppo --env
# TPACC-OnRamp-v0 --gym-packages tpacc_gym` reads this file (tpacc_gym/zoo.py). env_kwargs: the env
# config used for training: a busy on-ramp (600 veh/h) so that the ego meets merges and, after
# the breakdown, synchronized flow and its speed waves.
TPACC-OnRamp-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_kwargs:
    config:
      q_on: 600.0
