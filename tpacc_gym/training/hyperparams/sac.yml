# SAC on TPACC-OnRamp-v0, rl-zoo3 format (see ppo.yml for the env config).
TPACC-OnRamp-v0:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_kwargs:
    config:
      q_on: 600.0
