"""A law with Gaussian action noise, as an exploring policy drives: the diagnostic of issue
"Learning that reaches the bar" (does exploration noise alone break the road down?).

`NoisyPolicy(base, sigma)` adds N(0, sigma²) m/s² to each acceleration the base law asks for.
The noise of a row is a pure function of the row itself (a SplitMix64 hash of its float64
bits, with a salt, through Box–Muller), not of a generator's state: the same observation gets
the same noise in any batch, on any worker and in any order, so a sweep of a noisy policy is
as reproducible as one of its base law. Different vehicles and steps have different rows
(own speed, gap, leader, history), hence independent-looking noise; two vehicles with exactly
the same row (free flow at v_free with no leader in sight) share theirs.
"""

from __future__ import annotations

import numpy as np

from tpacc_gym.core.params import check_number

_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser on uint64 arrays."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def row_normals(rows: np.ndarray, salt: int = 0) -> np.ndarray:
    """One standard normal per row of a (K, F) array, a function of the row's float64 bits and
    `salt` only (K,)."""
    bits = np.ascontiguousarray(rows, np.float64).view(np.uint64)
    with np.errstate(over="ignore"):
        h = np.full(bits.shape[0], np.uint64(salt) * _GOLDEN + _GOLDEN, np.uint64)
        for j in range(bits.shape[1]):
            h = _mix(h ^ (bits[:, j] + _GOLDEN))
        h2 = _mix(h + _GOLDEN)
    u1 = ((h >> np.uint64(11)).astype(np.float64) + 0.5) / 2.0 ** 53      # (0, 1)
    u2 = (h2 >> np.uint64(11)).astype(np.float64) / 2.0 ** 53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


class NoisyPolicy:
    """`base`'s actions plus Gaussian noise of `sigma` m/s² (in [0, 3]) per acceleration, on
    the action contract's map (3 m/s² per action unit on either side), clipped to [-1, 1]."""

    native_model = None

    def __init__(self, base, sigma: float, salt: int = 0, name: str | None = None,
                 a_max: float = 3.0, b_max: float = 3.0):
        check_number("NoisyPolicy", "sigma", sigma, 0.0, 3.0)
        self.base, self.sigma, self.salt = base, float(sigma), int(salt)
        self.scale = 2.0 / (a_max + b_max)            # action units per m/s²
        self.name = name or f"{getattr(base, 'name', 'policy')} + noise {sigma:g} m/s²"
        self.limits = getattr(base, "limits", None)    # the action contract of its base law
        self.observation_space = getattr(base, "observation_space", None)
        self.action_space = getattr(base, "action_space", None)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """The base law's actions with this policy's noise: the noise is the policy, so it is
        there whatever `deterministic` says."""
        obs = np.asarray(observation, np.float64)
        single = obs.ndim == 1
        rows = np.atleast_2d(obs)
        actions, _ = self.base.predict(rows, deterministic=True)
        actions = np.asarray(actions, np.float64).reshape(-1, 1)
        noise = self.sigma * self.scale * row_normals(rows, self.salt)
        out = np.clip(actions + noise[:, None], -1.0, 1.0).astype(np.float32)
        return (out[0] if single else out), state

    def __repr__(self) -> str:
        return f"NoisyPolicy({self.name!r})"
