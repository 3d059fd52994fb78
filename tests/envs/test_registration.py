"""Registration of TPACC-OnRamp-v0 with gymnasium: by module prefix in a fresh interpreter, after
`import tpacc_gym`, idempotent, and in spawned vector-env workers (which inherit nothing of the
parent: the env must come from the registry, filled by the import, or the "tpacc_gym:" prefix).

Every check runs in a subprocess of its own. The module fixture first builds and steps the env
here, so the kernels are compiled and in numba's on-disk cache before the subprocesses load
them; with the cache switched off (TPACC_GYM_NUMBA_CACHE=0) each process compiles afresh, and
the timeouts are longer.
"""

import json
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest

import tpacc_gym
from tpacc_gym.control.reward import REWARD_TERMS
from tpacc_gym.core._jit import cache_enabled
from tpacc_gym.registration import ENV_ID, HIGHWAY_ENV_ID, register

# A short road and episode: the warm-up is the cost of a reset.
SMALL = {"road": {"length": 6000.0, "x_on": 4000.0}, "max_steps": 20}
OBS_SHAPE = (17,)                        # default observation: no follower, one frame
TIMEOUT_S = 60 if cache_enabled() else 600


@pytest.fixture(scope="module", autouse=True)
def warm_kernel_cache():
    env = gym.make(ENV_ID, config=SMALL)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    env.close()


def run_python(*args: str, timeout: float = TIMEOUT_S) -> dict:
    """Run a fresh interpreter with `args`; its last stdout line, as JSON."""
    out = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_code(code: str) -> dict:
    return run_python("-c", textwrap.dedent(code))


def test_make_by_module_prefix_without_importing_tpacc_gym():
    result = run_code(f"""
        import json, sys
        import gymnasium as gym
        import numpy as np
        before = "tpacc_gym" in sys.modules or {ENV_ID!r} in gym.registry
        env = gym.make("tpacc_gym:{ENV_ID}", config={SMALL!r})
        obs, _ = env.reset(seed=0)
        obs2, r, term, trunc, info = env.step(np.zeros(1, np.float32))
        print(json.dumps({{"before": before, "obs": list(obs.shape), "obs2": list(obs2.shape),
                           "r": float(r), "terms": sorted(info["rewards"]),
                           "entry": gym.spec({ENV_ID!r}).entry_point}}))
    """)
    assert not result["before"]                  # gymnasium imported the package itself
    assert result["obs"] == result["obs2"] == list(OBS_SHAPE)
    assert np.isfinite(result["r"]) and len(result["terms"]) == len(REWARD_TERMS)
    assert result["entry"] == "tpacc_gym.envs.onramp_env:TPACCOnRampEnv"


def test_make_after_import_and_registration_is_idempotent():
    # warnings as errors around register(): gymnasium warns when an id is registered again
    result = run_code(f"""
        import json, warnings
        import gymnasium as gym
        import numpy as np
        import tpacc_gym
        import tpacc_gym.registration
        n = len(gym.registry)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            tpacc_gym.registration.register()
            tpacc_gym.registration.register()
        spec = gym.spec({ENV_ID!r})
        env = gym.make({ENV_ID!r}, config={SMALL!r})
        obs, _ = env.reset(seed=0)
        print(json.dumps({{"same": len(gym.registry) == n, "obs": list(obs.shape),
                           "vector_entry": spec.vector_entry_point,
                           "highway": {HIGHWAY_ENV_ID!r} in gym.registry}}))
    """)
    assert result["same"] and result["highway"]
    assert result["obs"] == list(OBS_SHAPE)
    assert result["vector_entry"] == "tpacc_gym.envs.vector_env:TPACCOnRampVectorEnv"


def test_register_twice_in_process_warns_nothing():
    spec = gym.spec(ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register()
        register()
        tpacc_gym.registration.register()
    assert gym.spec(ENV_ID) is spec              # kept, not re-registered


def test_make_vec_async_with_spawned_workers():
    # make_vec's keyword arguments beyond its own go to the env (here: config)
    result = run_code(f"""
        import json
        import gymnasium as gym
        import numpy as np
        import tpacc_gym

        if __name__ == "__main__":
            envs = gym.make_vec({ENV_ID!r}, num_envs=2, vectorization_mode="async",
                                vector_kwargs={{"context": "spawn"}}, config={SMALL!r})
            obs, info = envs.reset(seed=0)
            obs2, r, term, trunc, info2 = envs.step(np.zeros((2, 1), np.float32))
            kind = type(envs).__name__
            envs.close()
            native = gym.make_vec({ENV_ID!r}, num_envs=2,
                                  vectorization_mode="vector_entry_point", config={SMALL!r})
            nobs, _ = native.reset(seed=0)
            print(json.dumps({{"kind": kind, "obs": list(obs.shape), "obs2": list(obs2.shape),
                               "r": list(r.shape), "term": list(term.shape),
                               "v": list(info2["ego"]["v"].shape),
                               "native": type(native).__name__, "nobs": list(nobs.shape)}}))
    """)
    assert result["kind"] == "AsyncVectorEnv"
    assert result["obs"] == result["obs2"] == [2, *OBS_SHAPE]
    assert result["r"] == result["term"] == result["v"] == [2]
    assert result["native"] == "TPACCOnRampVectorEnv" and result["nobs"] == [2, *OBS_SHAPE]


def test_async_vector_env_of_prefixed_makers_in_a_spawned_script(tmp_path):
    # spawn re-imports the main module in each worker: a script file with a __main__ guard
    script = tmp_path / "spawn_async.py"
    script.write_text(textwrap.dedent(f"""
        import json

        import gymnasium as gym
        import numpy as np

        CONFIG = {SMALL!r}


        def make():
            return gym.make("tpacc_gym:{ENV_ID}", config=CONFIG)


        if __name__ == "__main__":
            envs = gym.vector.AsyncVectorEnv([lambda: make()] * 2, context="spawn")
            obs, info = envs.reset(seed=0)
            obs2, r, term, trunc, info2 = envs.step(np.zeros((2, 1), np.float32))
            envs.close()
            print(json.dumps({{"obs": list(obs.shape), "obs2": list(obs2.shape),
                               "r": list(r.shape), "finite": bool(np.isfinite(r).all()),
                               "t": info2["t"].tolist()}}))
    """))
    result = run_python(str(script))
    assert result["obs"] == result["obs2"] == [2, *OBS_SHAPE]
    assert result["r"] == [2] and result["finite"] and result["t"] == [1, 1]
