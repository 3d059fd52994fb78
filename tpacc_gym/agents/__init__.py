"""Policies for TPACC-OnRamp-v0 and for the automated vehicles of a scenario: baselines (ACC,
TPACC, IDM), presets with the seed paper's parameters, and SB3 models loaded as policies. All
follow stable-baselines3's batched `predict` (`tpacc_gym.control.policy.Policy`)."""

from tpacc_gym.agents.baselines import ACCPolicy, ConstantPolicy, IDMPolicy, TPACCPolicy
from tpacc_gym.agents.presets import PRESETS, make_policy
from tpacc_gym.agents.sb3_models import SB3Policy, load_policy
from tpacc_gym.control.policy import Policy, PolicyController

__all__ = ["PRESETS", "ACCPolicy", "ConstantPolicy", "IDMPolicy", "Policy", "PolicyController",
           "SB3Policy", "TPACCPolicy", "load_policy", "make_policy"]
