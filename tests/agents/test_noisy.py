"""The noisy law of the alignment study: noise of the requested size, a pure function of each
row (the same in any batch and order), none at sigma 0."""

import numpy as np
import pytest

from tpacc_gym.agents import make_policy
from tpacc_gym.agents.baselines import ConstantPolicy
from tpacc_gym.agents.noisy import NoisyPolicy, row_normals


def test_row_normals_are_standard_and_a_function_of_the_row_alone():
    rows = np.random.default_rng(0).uniform(0, 1, (50_000, 17))
    z = row_normals(rows)
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1.0) < 0.02
    order = np.random.default_rng(1).permutation(len(rows))
    np.testing.assert_array_equal(row_normals(rows[order]), z[order])
    np.testing.assert_array_equal(row_normals(rows[:3]), z[:3])          # any batch
    assert abs(np.corrcoef(z, row_normals(rows, salt=1))[0, 1]) < 0.02   # salt: other noise


def test_the_noise_has_sigma_in_m_per_s2_and_none_at_zero():
    base = ConstantPolicy(0.0)                   # asks for 0 m/s²: no clipping at ±3
    obs = np.random.default_rng(2).uniform(0, 1, (20_000, 17)).astype(np.float32)
    d = NoisyPolicy(base, 0.4).predict(obs)[0].ravel() * 3.0
    assert abs(d.std() - 0.4) < 0.02 and abs(d.mean()) < 0.02
    assert make_policy("tpacc-noise-0.4").sigma == 0.4
    tpacc = make_policy("tpacc-kdv-0.6")
    np.testing.assert_allclose(NoisyPolicy(tpacc, 0.0).predict(obs)[0], tpacc.predict(obs)[0])
    with pytest.raises(ValueError, match="NoisyPolicy.sigma"):
        NoisyPolicy(base, -0.1)
