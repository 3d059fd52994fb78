# Policy search by CMA-ES (tpacc_gym.training.policy_search; keys: its SearchSettings).
# The policy drives every automated vehicle, as on the board. --steps sets the generations.
TPACC-Fleet-v0:
  policy: mlp              # or law (the safe-speed law plus merge-aware terms, 9 parameters)
  hidden: [8]
  population: 12           # candidates per generation (plus the mean, scored on the same seeds)
  sigma0: 0.3
  generations: 30
  runs: 24                 # realisations per flow, 30 min each
  q_ons: [380, 400]        # q_in 2000: q_sum 2380 and 2400, around the best classical q_P
  low_q_ons: [320]         # 2 % share at q_sum 2320, weight low_weight
  low_weight: 0.25
  seed_base: 1000          # generation k on seed 1000 + k; the boards' seeds 0 and 1 never
