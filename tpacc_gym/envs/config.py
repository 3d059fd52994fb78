"""Configuration of TPACC-OnRamp-v0, highway-env style: `default_config()`, validated merges.

Unknown keys and bad values are errors naming the key and what is allowed. The traffic part
becomes a `Scenario` (validated there); the rest is checked here.
"""

from __future__ import annotations

import copy
import dataclasses

from tpacc_gym.control.episode import MAX_FOLLOWERS
from tpacc_gym.control.reward import DEFAULT_HEADWAY_BAND, DEFAULT_WEIGHTS, REWARD_TERMS
from tpacc_gym.core.params import (
    GRID,
    ACCParams,
    ExternalParams,
    KKParams,
    RoadParams,
    TPACCParams,
    check_number,
)
from tpacc_gym.core.scenario import Scenario

__all__ = ["CONFIG_HELP", "REWARD_TERMS", "config_table", "default_config", "ego_lanes",
           "merge_config", "reset_config_update", "scenario", "validate"]
EGO_LANES = ("main", "ramp", "both")
# Smallest inflow of the ego's lane, veh/h: a vehicle to become the ego arrives within 1 h.
MIN_EGO_LANE_FLOW = 1.0
GROUPS = {"acc": ACCParams, "tpacc": TPACCParams, "kk": KKParams, "road": RoadParams}


def default_config() -> dict:
    """A fresh copy of the default configuration (the seed paper's traffic, 2 % TPACC)."""
    return {
        # traffic (Scenario fields)
        "q_in": 2000.0, "q_on": 320.0, "av_share": 0.0, "av_model": "tpacc",
        "acc": {}, "tpacc": {}, "kk": {}, "road": {}, "warmup": None,
        # the ego: one externally controlled vehicle
        "ego_lane": "main",              # "main": on the main road; "ramp": on the on-ramp;
                                         # "both": on the on-ramp with ramp_probability
        "ramp_probability": 0.25,        # chance of an on-ramp ego with ego_lane = "both" (it
                                         # has to merge: merge-heavy episodes)
        "ego_start": [200.0, 1000.0],    # m upstream of x_on (main) / of the ramp end (ramp):
                                         # a number, or [lo, hi] drawn uniformly per episode
        "a_max": 3.0, "b_max": 3.0,      # m/s², action range [-b_max, a_max]
        # episode
        "max_steps": 600,                # s of simulated time before truncation
        "traffic_horizon": 1800.0,       # s of traffic (after the warm-up) that successive
                                         # episodes share; later resets warm a new road up
        "fresh_road_probability": 0.25,  # chance that a reset warms a new road up anyway, so
                                         # episodes start in free flow as well as in the
                                         # congested traffic that a long-run road ends up in
        "warm_snapshots": 0,             # > 0: a fresh road starts from one of this many
                                         # warmed-up roads (each warmed once, then kept) with a
                                         # new noise stream, instead of a warm-up of its own
        # records
        "record_episode": False,         # keep a speed map for `plot_episode` (10 s x 50 m)
        # observation
        "follower": False,               # add the follower's gap and speed
        "frames": 1,                     # frames stacked, oldest first
        # action
        "action": "continuous",          # or "discrete"
        "discrete_actions": [-3.0, -1.5, -0.5, 0.0, 0.5, 1.5, 3.0],   # m/s²
        # reward: weighted sum of named terms (tpacc_gym.control.reward says why each is there)
        "reward_weights": dict(DEFAULT_WEIGHTS),
        "headway_band": list(DEFAULT_HEADWAY_BAND),   # s, [τ_low, τ_high]: free headways
        "disturbance_followers": 3,      # followers whose speed drops count
    }


# What each config key means and what it allows (the env's docstring table, `config_table`;
# tests/envs/test_onramp_env.py checks that every key of `default_config` is here).
CONFIG_HELP = {
    "q_in": ("main-road inflow, veh/h", "[0, 3600]"),
    "q_on": ("on-ramp inflow from the end of the warm-up, veh/h", "[0, 3600]"),
    "av_share": ("share of automated vehicles in both inflows", "[0, 1]"),
    "av_model": ("what the automated vehicles drive", '"tpacc", "acc", "external"'),
    "acc": ("ACCParams fields (classical ACC)", "docs/model.md#classical-acc"),
    "tpacc": ("TPACCParams fields", "docs/model.md#tpacc"),
    "kk": ("KKParams fields (human drivers)", "docs/model.md#human-drivers"),
    "road": ("RoadParams fields (length, x_on, merge and ramp lengths, ...)", "docs/model.md#road"),
    "warmup": ("warm-up before q_on starts, s (None: L/v_free + 5 min)", "None or [0, 86400]"),
    "ego_lane": ("lane the ego starts on", '"main", "ramp", "both"'),
    "ramp_probability": ('chance of an on-ramp ego with ego_lane "both"', "[0, 1]"),
    "ego_start": ("m upstream of x_on (main) or of the ramp's end: a number or [lo, hi]",
                  "within the lane"),
    "a_max": ("largest requested acceleration, m/s² (action +1)", "[0.01, 10]"),
    "b_max": ("largest requested deceleration, m/s² (action -1)", "[0.01, 10]"),
    "max_steps": ("steps (s) before truncation", "[1, 10^7]"),
    "traffic_horizon": ("s of traffic that successive episodes share", "[0, 86400]"),
    "fresh_road_probability": ("chance that a reset starts a fresh road anyway", "[0, 1]"),
    "warm_snapshots": ("> 0: fresh roads start from this many kept warmed-up roads",
                       "[0, 1024]"),
    "record_episode": ("keep a speed map for plot_episode (10 s x 50 m)", "True / False"),
    "follower": ("add the follower's gap and speed to the observation", "True / False"),
    "frames": ("observation frames stacked, oldest first", "[1, 64]"),
    "action": ("action space", '"continuous", "discrete"'),
    "discrete_actions": ("accelerations of the discrete actions, m/s²", "[-b_max, a_max] each"),
    "reward_weights": ("weight of each reward term (control.reward)", "[-10^6, 10^6] each"),
    "headway_band": ("[τ_low, τ_high] of free time headways, s", "0.1 ≤ τ_low ≤ τ_high ≤ 100"),
    "disturbance_followers": ("followers whose speed drops the disturbance term counts",
                              f"[0, {MAX_FOLLOWERS}]"),
}


def config_table() -> str:
    """The markdown table of every config key: its default (`default_config()`), meaning and
    allowed values."""
    rows = ["| key | default | meaning | allowed |", "|---|---|---|---|"]
    for key, value in default_config().items():
        meaning, allowed = CONFIG_HELP[key]
        shown = "{...}" if key == "reward_weights" else repr(value)
        rows.append(f"| `{key}` | `{shown}` | {meaning} | {allowed} |")
    weights = ", ".join(f"{t} {w:g}" for t, w in default_config()["reward_weights"].items())
    return "\n".join(rows) + f"\n\nDefault reward_weights: {weights}.\n"


def reset_config_update(options: dict | None) -> dict | None:
    """The config update a `reset(options=...)` asks for (None: keep the config); options may
    only hold "config" (ValueError naming any other key)."""
    if not options:
        return None
    unknown = sorted(set(options) - {"config"})
    if unknown:
        raise ValueError(f"reset options: unknown key(s) {unknown}; allowed: ['config']")
    return options.get("config")


def merge_config(base: dict, update: dict | None) -> dict:
    """`base` with `update` applied (unknown keys are an error), validated."""
    config = apply_update(base, update, REWARD_TERMS)
    validate(config)
    return config


def apply_update(base: dict, update: dict | None, terms: tuple[str, ...],
                 terms_note: str = "allowed terms") -> dict:
    """A copy of `base` with `update` applied, not validated: unknown keys, and reward-weight
    terms outside `terms`, are errors naming them (terms_note says what `terms` are)."""
    config = copy.deepcopy(base)
    if not update:
        return config
    if not isinstance(update, dict):
        raise TypeError(f"config must be a dict, not {type(update).__name__}")
    unknown = sorted(set(update) - set(config))
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; allowed keys: {sorted(config)}")
    for key, value in update.items():
        if key == "reward_weights":
            if not isinstance(value, dict):
                raise TypeError("config['reward_weights'] must be a dict")
            bad = sorted(set(value) - set(terms))
            if bad:
                raise ValueError(f"config['reward_weights']: unknown term(s) {bad}; "
                                 f"{terms_note}: {list(terms)}")
            config[key] = {**config[key], **value}
        else:
            config[key] = copy.deepcopy(value)
    return config


def parameter_groups(config: dict, groups: dict) -> dict:
    """The parameter dataclasses of a config's groups (key -> class; a dict of fields or an
    instance each), TypeError naming a group that is neither."""
    out = {}
    for key, cls in groups.items():
        value = config[key]
        if dataclasses.is_dataclass(value):
            out[key] = value
        elif isinstance(value, dict):
            out[key] = cls(**value)
        else:
            raise TypeError(f"config['{key}'] must be a dict of {cls.__name__} fields")
    return out


def validate(config: dict) -> None:
    """Raise ValueError/TypeError naming the key and the allowed values."""
    road = scenario(config).road
    if config["ego_lane"] not in EGO_LANES:
        raise ValueError(f"config['ego_lane'] = {config['ego_lane']!r} is not one of "
                         f"{list(EGO_LANES)}")
    check_number("config", "ramp_probability", config["ramp_probability"], 0.0, 1.0)
    start = ego_start_range(config)
    check_number("config", "fresh_road_probability", config["fresh_road_probability"], 0.0,
                 1.0)
    for key in ("a_max", "b_max"):
        check_number("config", key, config[key], GRID, 10.0)
    check_number("config", "max_steps", config["max_steps"], 1, 10**7, integer=True)
    check_number("config", "traffic_horizon", config["traffic_horizon"], 0.0, 86400.0)
    check_number("config", "warm_snapshots", config["warm_snapshots"], 0, 1024, integer=True)
    if not isinstance(config["record_episode"], bool):
        raise TypeError(f"config['record_episode'] = {config['record_episode']!r} must be True "
                        f"or False")
    if not isinstance(config["follower"], bool):
        raise TypeError(f"config['follower'] = {config['follower']!r} must be True or False")
    check_number("config", "frames", config["frames"], 1, 64, integer=True)
    if config["action"] not in ("continuous", "discrete"):
        raise ValueError(f"config['action'] = {config['action']!r} is not one of "
                         f"['continuous', 'discrete']")
    actions = config["discrete_actions"]
    if not isinstance(actions, (list, tuple)) or not actions:
        raise ValueError("config['discrete_actions'] must be a non-empty list of m/s²")
    for i, a in enumerate(actions):
        check_number("config", f"discrete_actions[{i}]", a, -config["b_max"], config["a_max"])
    for term, w in config["reward_weights"].items():
        check_number("config", f"reward_weights['{term}']", w, -1e6, 1e6)
    band = config["headway_band"]
    if not isinstance(band, (list, tuple)) or len(band) != 2:
        raise ValueError(f"config['headway_band'] = {band!r} must be [τ_low, τ_high] in s")
    check_number("config", "headway_band[0]", band[0], 0.1, 100.0)
    check_number("config", "headway_band[1]", band[1], band[0], 100.0)
    check_number("config", "disturbance_followers", config["disturbance_followers"], 0,
                 MAX_FOLLOWERS, integer=True)
    for lane in ego_lanes(config):
        _check_ego_lane(config, road, lane, start)


def ego_lanes(config: dict) -> tuple[str, ...]:
    """The lanes an ego of this config can start on ("main", "ramp")."""
    if config["ego_lane"] == "both":
        return ("main", "ramp") if config["ramp_probability"] > 0 else ("main",)
    return (config["ego_lane"],)


def _check_ego_lane(config: dict, road, lane: str, start: tuple[float, float]) -> None:
    """An ego can start on `lane`: an inflow, room upstream of the merge, an on-ramp long
    enough to be on it for a step."""
    lane_flow = "q_in" if lane == "main" else "q_on"
    if config[lane_flow] < MIN_EGO_LANE_FLOW:
        raise ValueError(f"config['{lane_flow}'] = {config[lane_flow]!r}: the ego lane "
                         f"(ego_lane = {config['ego_lane']!r}) needs an inflow of at least "
                         f"{MIN_EGO_LANE_FLOW:g} veh/h so that a vehicle can become the ego")
    if lane == "main":
        if road.x_on < 1.0:
            raise ValueError(f"config['road']['x_on'] = {road.x_on!r}: an ego on the main road "
                             f"(ego_lane = {config['ego_lane']!r}) needs x_on >= 1 m (it starts "
                             f"upstream of the merge)")
        for k, value in enumerate(start):
            check_number("config", f"ego_start[{k}]" if k or start[0] != start[1] else
                         "ego_start", value, 0.0, road.x_on - 1.0)
    elif road.ramp_length < road.v_free_on * 1.0:
        raise ValueError(f"config['road']['ramp_length'] = {road.ramp_length!r} m: an ego on "
                         f"the on-ramp (ego_lane = {config['ego_lane']!r}) needs an on-ramp of "
                         f"at least v_free_on · 1 s = {road.v_free_on:g} m, so that an entering "
                         f"vehicle is on it for a step before it can merge (and can become the "
                         f"ego)")


def ego_start_range(config: dict) -> tuple[float, float]:
    """(lo, hi) m of config['ego_start'] (a number is lo = hi); ValueError naming the key."""
    value = config["ego_start"]
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"config['ego_start'] = {value!r} must be a number or [lo, hi] in m")
        check_number("config", "ego_start[0]", value[0], 0.0, 100000.0)
        check_number("config", "ego_start[1]", value[1], value[0], 100000.0)
        return float(value[0]), float(value[1])
    check_number("config", "ego_start", value, 0.0, 100000.0)
    return float(value), float(value)


def scenario(config: dict) -> Scenario:
    """The traffic `Scenario` of a config (its own validation names the field)."""
    if config["av_model"] not in ("acc", "tpacc"):
        raise ValueError(f"config['av_model'] = {config['av_model']!r} is not one of "
                         f"['acc', 'tpacc'] (the ego is the one externally controlled vehicle)")
    groups = parameter_groups(config, GROUPS)
    return Scenario(q_in=config["q_in"], q_on=config["q_on"], av_share=config["av_share"],
                    av_model=config["av_model"], warmup=config["warmup"],
                    external=ExternalParams(a_max=config["a_max"], b_max=config["b_max"]),
                    **groups)
