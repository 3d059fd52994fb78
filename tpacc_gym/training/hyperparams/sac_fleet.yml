# SAC on the fleet env at 20 % share (see ppo_fleet.yml). One vector step adds 256 transitions
# (4 roads × 64 slots); 16 gradient steps of 512 per vector step.
TPACC-Fleet-v0:
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  learning_starts: 20000
  batch_size: 512
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 16
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_kwargs:
    n_roads: 4
    slots_per_road: 64
    config:
      preset: 20pct
      max_steps: 600
