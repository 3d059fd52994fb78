"""A user's own policy factory for the --trust-code tests (imported by the sweep's workers)."""

import numpy as np


class Constant:
    """Action `value` for every vehicle."""

    def __init__(self, value: float):
        self.value = value

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.full((len(observation), 1), self.value, np.float32), None


def make(argument: str) -> Constant:
    return Constant(float(argument))
