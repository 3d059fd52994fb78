# Policy search by augmented random search, V1-t (Mania et al. 2018;
# tpacc_gym.training.policy_search). --steps sets the generations.
TPACC-Fleet-v0:
  policy: mlp
  hidden: [8]
  population: 6            # directions per generation, 2 evaluations each
  top: 3                   # the best directions used in the step
  sigma0: 0.05             # exploration noise nu
  step_size: 0.02          # alpha
  generations: 30
  runs: 24
  q_ons: [380, 400]
  low_q_ons: [320]
  low_weight: 0.25
  seed_base: 1000
