"""Configuration of the fleet env: `default_config()`, the share presets, validated merges.

The traffic part becomes a `Scenario` whose automated vehicles warm up as TPACC and then are
driven by the shared policy (`control.fleet`). Unknown keys and bad values are errors naming the
key and what is allowed; a config whose share yields no automated vehicle is refused.
"""

from __future__ import annotations

import copy

from tpacc_gym.control.fleet import FleetParams
from tpacc_gym.control.reward import (
    DEFAULT_HEADWAY_BAND,
    FLEET_DEFAULT_WEIGHTS,
    FLEET_TERMS,
    weight_vector,
)
from tpacc_gym.core.params import GRID, ExternalParams, KKParams, RoadParams, TPACCParams
from tpacc_gym.core.params import check_number as _check_number
from tpacc_gym.core.scenario import Scenario
from tpacc_gym.envs.config import apply_update, parameter_groups

# The leaderboard's P(B) points: q_in 2000 veh/h, q_on 320 veh/h (q_sum 2320), 2 % or 20 % AVs.
PRESETS = {
    "2pct": {"q_in": 2000.0, "q_on": 320.0, "av_share": 0.02},
    "20pct": {"q_in": 2000.0, "q_on": 320.0, "av_share": 0.2},
}
GROUPS = {"tpacc": TPACCParams, "kk": KKParams, "road": RoadParams}
# Fewest automated vehicles a config must let enter per episode (expected value).
MIN_EXPECTED_AVS = 1.0


def check_number(key: str, value, low, high, integer: bool = False) -> None:
    _check_number("config", key, value, low, high, integer=integer)


def default_config() -> dict:
    """A fresh copy of the default configuration (preset "20pct")."""
    return {
        # traffic (Scenario fields); the AVs warm up as TPACC with the "tpacc" parameters
        **copy.deepcopy(PRESETS["20pct"]),
        "kk": {}, "road": {}, "tpacc": {}, "warmup": None,
        "a_max": 3.0, "b_max": 3.0,          # m/s², action range [-b_max, a_max]
        "max_steps": 1800,                   # s of a road's episode (the P(B) runs' T_ob)
        # reward (tpacc_gym.control.reward): weights of the terms in FLEET_TERMS
        "reward_weights": dict(FLEET_DEFAULT_WEIGHTS),
        "headway_band": list(DEFAULT_HEADWAY_BAND),   # s, [τ_low, τ_high]: free headways
    }


def preset_config(name: str) -> dict:
    """The default config with the share preset `name` ("2pct" or "20pct") applied."""
    if name not in PRESETS:
        raise ValueError(f"fleet preset {name!r} is not one of {sorted(PRESETS)}")
    return merge_config(default_config(), PRESETS[name])


def merge_config(base: dict, update: dict | None) -> dict:
    """`base` with `update` applied (a "preset" key first), validated."""
    config = copy.deepcopy(base)
    if update is not None and not isinstance(update, dict):
        raise TypeError(f"config must be a dict, not {type(update).__name__}")
    update = dict(update or {})
    if "preset" in update:
        name = update.pop("preset")
        if name not in PRESETS:
            raise ValueError(f"config['preset'] = {name!r} is not one of {sorted(PRESETS)}")
        config.update(copy.deepcopy(PRESETS[name]))
    config = apply_update(config, update, FLEET_TERMS,
                          "terms the fleet env measures (speed_dip and disturbance are the "
                          "single ego's)")
    validate(config)
    return config


def validate(config: dict) -> None:
    """Raise ValueError/TypeError naming the key and the allowed values."""
    sc = scenario(config)
    for key in ("a_max", "b_max"):
        check_number(key, config[key], GRID, 10.0)
    check_number("max_steps", config["max_steps"], 1, 10**7, integer=True)
    for term, w in config["reward_weights"].items():
        check_number(f"reward_weights['{term}']", w, -1e6, 1e6)
    band = config["headway_band"]
    if not isinstance(band, (list, tuple)) or len(band) != 2:
        raise ValueError(f"config['headway_band'] = {band!r} must be [τ_low, τ_high] in s")
    check_number("headway_band[0]", band[0], 0.1, 100.0)
    check_number("headway_band[1]", band[1], band[0], 100.0)
    expected = expected_avs(config)
    if expected < MIN_EXPECTED_AVS:
        raise ValueError(
            f"config['av_share'] = {config['av_share']!r}: with q_in = {sc.q_in:g} and "
            f"q_on = {sc.q_on:g} veh/h an episode (warm-up {sc.warmup_steps} s + max_steps "
            f"{config['max_steps']} s) lets {expected:.3g} automated vehicles enter on average; "
            f"the fleet env needs at least {MIN_EXPECTED_AVS:g} (raise av_share, the flows or "
            f"max_steps)")


def vehicles_due(config: dict) -> float:
    """Vehicles due in one episode (warm-up and steps; the on-ramp flows after the warm-up)."""
    sc = scenario(config)
    return (sc.q_in * (sc.warmup_steps + config["max_steps"])
            + sc.q_on * config["max_steps"]) / 3600.0


def expected_avs(config: dict) -> float:
    """Automated vehicles expected to enter in one episode (warm-up and steps), vehicles."""
    return float(config["av_share"]) * vehicles_due(config)


def scenario(config: dict) -> Scenario:
    """The traffic `Scenario` of a config (its own validation names the field)."""
    check_number("av_share", config["av_share"], 0.0, 1.0)
    groups = parameter_groups(config, GROUPS)
    return Scenario(q_in=config["q_in"], q_on=config["q_on"], av_share=config["av_share"],
                    av_model="tpacc", warmup=config["warmup"],
                    external=ExternalParams(a_max=config["a_max"], b_max=config["b_max"]),
                    **groups)


def fleet_params(config: dict, sc: Scenario) -> FleetParams:
    """The reward constants of a config."""
    return FleetParams(weights=weight_vector(config["reward_weights"]), v_free=float(sc.kk.v_free),
                       v_free_on=float(sc.road.v_free_on),
                       a_max=float(config["a_max"]), band_lo=float(config["headway_band"][0]),
                       band_hi=float(config["headway_band"][1]), per_vehicle=3600.0 / sc.q_sum)
