"""Evaluation (and, later, training) of policies for TPACC-OnRamp-v0:
`tpacc_gym.training.evaluate`."""
