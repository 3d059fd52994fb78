"""TPACC-OnRamp-v0: checkers, configuration, determinism, bad input, baselines drive the ego."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tpacc_gym  # noqa: F401  (registers the env)
from tpacc_gym.control.external import OBS_INDEX
from tpacc_gym.core.acc_tpacc import acc_acceleration
from tpacc_gym.core.noise import realisation_rng
from tpacc_gym.core.runner import BatchSimulator
from tpacc_gym.core.state import MAIN, VTYPE_ACC
from tpacc_gym.envs import ENV_ID, accel_to_action, default_config

FAST = {"road": {"length": 6000.0, "x_on": 4000.0}, "max_steps": 200}


def run_episode(env, seed, action=0.2, steps=60):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(np.array([action], np.float32))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return np.array(out[1:]), info


def test_gymnasium_and_sb3_checkers_pass_without_warnings():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make(ENV_ID, config=FAST).unwrapped)
    with _no_warnings():
        sb3_check_env(gym.make(ENV_ID, config=FAST))


class _no_warnings:
    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings(record=True)
        self.caught = self._cm.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._cm.__exit__(*exc)
        assert not self.caught, [str(w.message) for w in self.caught]


def test_registration_is_idempotent_and_works_in_a_spawned_process():
    tpacc_gym.envs.register()
    assert ENV_ID in gym.registry
    code = ("import gymnasium as gym; e = gym.make('tpacc_gym:TPACC-OnRamp-v0', "
            "config={'max_steps': 5}); o, _ = e.reset(seed=0); print(o.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(17,)"


def test_same_seed_same_episode_different_seed_differs():
    env = gym.make(ENV_ID, config=FAST)
    a, info_a = run_episode(env, 3)
    b, info_b = run_episode(env, 3)
    c, _ = run_episode(env, 4)
    assert np.array_equal(a, b) and info_a["rewards"] == info_b["rewards"]
    assert not np.array_equal(a, c[: len(a)])


def test_episode_terminates_when_the_ego_leaves_the_road():
    env = gym.make(ENV_ID, config={"road": {"length": 6000.0, "x_on": 4000.0},
                                   "max_steps": 1000})
    steps, info = run_episode(env, 1, action=1.0, steps=1000)
    assert len(steps) < 300 and info["ego"]["x_rel_merge"] > 1900.0
    assert set(info["rewards"]) == set(default_config()["reward_weights"])


def test_observations_are_float32_in_bounds_with_named_layout():
    env = gym.make(ENV_ID, config={**FAST, "follower": True, "frames": 3})
    obs, _ = env.reset(seed=0)
    names = env.unwrapped.observation_names
    assert obs.dtype == np.float32 and obs.shape == (len(names),) == (3 * 20,)
    assert env.observation_space.contains(obs)
    assert names[0] == "v@t-2" and names[-1] == "has_follower@t-0"


def test_bad_config_and_options_name_the_key():
    with pytest.raises(ValueError, match="unknown config key.*'speed'.*allowed keys"):
        gym.make(ENV_ID, config={"speed": 3})
    with pytest.raises(ValueError, match="q_in = -5"):
        gym.make(ENV_ID, config={"q_in": -5})
    with pytest.raises(ValueError, match="ego_lane"):
        gym.make(ENV_ID, config={"ego_lane": "left"})
    with pytest.raises(ValueError, match="reward_weights.*'speedy'"):
        gym.make(ENV_ID, config={"reward_weights": {"speedy": 1.0}})
    env = gym.make(ENV_ID, config=FAST)
    with pytest.raises(ValueError, match="unknown key"):
        env.reset(options={"cfg": {}})
    with pytest.raises(ValueError, match="frames"):
        env.reset(options={"config": {"frames": 0}})


def test_step_before_reset_and_non_finite_actions_fail_clearly():
    env = gym.make(ENV_ID, config=FAST).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0], np.float32))
    env.reset(seed=0)
    before = env.sim.state.x.copy()
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([bad], np.float32))
    assert np.array_equal(env.sim.state.x, before)
    env.step(np.array([7.0], np.float32))            # outside the box: clipped to a_max


@pytest.mark.parametrize("bad, error, match", [
    (None, TypeError, "action = None"),
    ("0.5", TypeError, "dtype <U3"),
    (np.array(["0.5"]), TypeError, "is not a real number"),
    (np.array([0.5 + 1j]), TypeError, "complex128"),
    ([True], TypeError, "dtype bool"),
    (np.zeros((1, 1), np.float32), ValueError, r"shape \(1,\), got \(1, 1\)"),
    (np.zeros(2, np.float32), ValueError, r"got \(2,\)"),
])
def test_actions_of_the_wrong_type_or_shape_are_refused_and_change_nothing(bad, error, match):
    env = gym.make(ENV_ID, config=FAST).unwrapped
    env.reset(seed=0)
    before = env.sim.state.x.copy()
    with pytest.raises(error, match=match):
        env.step(bad)
    assert np.array_equal(env.sim.state.x, before)
    env.step(0.5)                                     # a plain number is fine
    env.step(np.array([1], np.int64))                 # so is an integer array


def test_discrete_actions_must_be_integers_in_range():
    env = gym.make(ENV_ID, config=dict(FAST, action="discrete")).unwrapped
    env.reset(seed=0)
    for bad in (1.0, True, "3", None):
        with pytest.raises(TypeError, match="integer in Discrete"):
            env.step(bad)
    for bad in (-1, 7, np.array([[3]])):
        with pytest.raises(ValueError, match="not in Discrete"):
            env.step(bad)
    env.step(np.int64(3))


def test_reset_options_change_the_config():
    env = gym.make(ENV_ID, config=FAST)
    env.reset(seed=0, options={"config": {"action": "discrete"}})
    assert isinstance(env.unwrapped.action_space, gym.spaces.Discrete)
    obs, r, *_ = env.unwrapped.step(3)
    with pytest.raises(ValueError, match="not in Discrete"):
        env.unwrapped.step(99)


def test_acc_baseline_driving_the_ego_equals_a_simulated_acc_vehicle():
    cfg = {**FAST, "max_steps": 150}
    env = gym.make(ENV_ID, config=cfg).unwrapped
    obs, info = env.reset(seed=11)
    acc = env.scenario.acc
    sim = BatchSimulator(env.scenario, [realisation_rng(env.stream, 0)], duration=200)
    sim.advance(env.scenario.warmup_steps)
    sim.set_vehicle_type(0, env.ego, VTYPE_ACC)
    g, v, vl = OBS_INDEX["gap"], OBS_INDEX["v"], OBS_INDEX["v_leader"]
    for _ in range(150):
        row = info["ego_observation"]
        a = acc_acceleration(row[g], row[v], row[vl], acc.k1, acc.k2, acc.tau_d)
        action = np.clip(accel_to_action(a, env.config["a_max"], env.config["b_max"]), -1, 1)
        obs, r, term, trunc, info = env.step(np.array([action], np.float32))
        sim.advance(1)
        st = sim.state
        lo, n = int(st.head[0, MAIN]), int(st.count[0, MAIN])
        hit = np.flatnonzero(st.vid[0, MAIN, lo: lo + n] == env.ego)
        if term:
            assert hit.size == 0
            break
        k = lo + int(hit[0])
        assert st.v[0, MAIN, k] / 100.0 == info["ego"]["v"]
        assert (st.x[0, MAIN, k] - env.sim.kp.x_on) / 100.0 == info["ego"]["x_rel_merge"]


def test_rgb_array_rendering_and_record_video(tmp_path):
    pytest.importorskip("highway_env")
    env = gym.make(ENV_ID, render_mode="rgb_array", config={**FAST, "av_share": 0.5})
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (200, 960, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7]}
    assert (50, 200, 0) in colours                       # the ego is drawn, centred
    band = frame[:44]                                    # the readout band, with dark text
    assert (band == (235, 235, 235)).all(axis=2).mean() > 0.5 and (band < 100).all(axis=2).any()
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    video = RecordVideo(gym.make(ENV_ID, render_mode="rgb_array", config=FAST),
                        str(tmp_path / "videos"), episode_trigger=lambda e: True,
                        disable_logger=True)
    video.reset(seed=1)
    for _ in range(10):
        video.step(np.array([0.0], np.float32))
    video.close()
    assert list((tmp_path / "videos").glob("*.mp4")), "no video written"
    from tpacc_gym.envs import TPACCOnRampEnv

    with pytest.raises(ValueError, match="render_mode"):
        TPACCOnRampEnv(render_mode="ascii")


def test_episode_time_space_diagram(tmp_path):
    env = gym.make(ENV_ID, config={**FAST, "record_episode": True})
    env.reset(seed=0)
    for _ in range(40):
        env.step(np.array([0.0], np.float32))
    ax = env.unwrapped.plot_episode(tmp_path / "episode.png")
    assert (tmp_path / "episode.png").stat().st_size > 5000
    assert ax.get_legend().get_texts()[0].get_text() == "ego"
    assert len(env.unwrapped.track) == 41
    with pytest.raises(RuntimeError, match="record_episode"):
        plain = gym.make(ENV_ID, config=FAST)
        plain.reset(seed=0)
        plain.unwrapped.plot_episode()


def test_the_env_class_carries_gymnasiums_sections_and_the_config_table():
    from tpacc_gym.envs.config import CONFIG_HELP, config_table, default_config
    from tpacc_gym.envs.onramp_env import TPACCOnRampEnv

    doc = gym.make(ENV_ID).unwrapped.__doc__
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards",
                    "## Starting State", "## Episode End", "## Arguments", "## Config keys"):
        assert section in doc, section
    assert set(CONFIG_HELP) == set(default_config())          # every key explained, no stale one
    table = [ln.strip() for ln in doc.split("## Config keys", 1)[1].splitlines() if ln.strip()]
    assert table == [ln for ln in config_table().splitlines() if ln.strip()]
    for key, value in default_config().items():
        if key != "reward_weights":
            assert f"| `{key}` | `{value!r}` |" in doc, key
    assert "envs.observation" not in doc.replace("control.observation", "")
    assert TPACCOnRampEnv.default_config() == default_config()


def test_configure_sets_keys_for_the_next_reset_as_highway_env_does():
    env = gym.make(ENV_ID, config=FAST)
    env.reset(seed=0)
    env.unwrapped.configure({"frames": 2})
    assert env.unwrapped.config["frames"] == 1               # not before the reset
    obs, _ = env.reset(seed=0)
    assert env.unwrapped.config["frames"] == 2 and obs.shape == (34,)
    with pytest.raises(ValueError, match="frames"):
        env.unwrapped.configure({"frames": 0})               # checked at once
    obs, _ = env.reset(seed=0)
    assert obs.shape == (34,)


def test_interpolation_between_steps_matches_vehicles_by_id():
    from tpacc_gym.envs.render import Readout, Snapshot, interpolate, interpolate_readout

    a = Snapshot(np.array([1, 2, 3]), np.array([0.0, 50.0, 100.0]), np.array([0.0, 4.0, 0.0]),
                 np.array([10.0, 20.0, 30.0]), np.array([0, 0, 1]))
    b = Snapshot(np.array([2, 3, 4]), np.array([70.0, 130.0, 5.0]), np.array([0.0, 0.0, 0.0]),
                 np.array([20.0, 30.0, 1.0]), np.array([0, 1, 2]))
    mid = interpolate(a, b, 0.25)
    assert mid.vid.tolist() == [2, 3, 4, 1]               # 4 has just entered, 1 is leaving
    assert mid.x.tolist() == [55.0, 107.5, 5.0, 2.5]      # 50 + 0.25 * 20, ..., 0 + 0.25 * 10
    assert mid.y.tolist() == [3.0, 0.0, 0.0, 0.0]         # 2 merges from the ramp (y = 4 m)
    assert interpolate(a, b, 1.0).vid.tolist() == [2, 3, 4]   # at step b, 1 has left
    r = interpolate_readout(Readout(t=4, v=20.0, gap=30.0, x_rel=-100.0),
                            Readout(t=5, v=22.0, gap=None, x_rel=-79.0, caps=1, caps_total=3), 0.5)
    assert (r.t, r.v, r.gap, r.x_rel, r.caps, r.caps_total) == (4.5, 21.0, None, -89.5, 1, 3)
    assert "no leader" in r.lines()[0] and "capped" in r.lines()[1]


def test_smooth_video_has_ten_interpolated_frames_per_step_and_a_readout(tmp_path):
    """RecordSmoothVideo: 1 + 10 × steps frames at 10 fps; a frame read back from the mp4 has
    the readout band and the shaded merge zone, and the vehicles move between two steps."""
    pytest.importorskip("highway_env")
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip

    from tpacc_gym.envs.render import MERGE_ZONE_RGBA
    from tpacc_gym.envs.video import RecordSmoothVideo

    env = gym.make(ENV_ID, render_mode="rgb_array", config={**FAST, "ego_start": [60.0, 80.0]})
    video = RecordSmoothVideo(env, str(tmp_path / "v"), episode_trigger=lambda e: True)
    assert video.frames_per_sec == 10
    video.reset(seed=2)
    steps = 6
    for _ in range(steps):
        video.step(np.array([0.0], np.float32))
    assert len(video.recorded_frames) == 1 + 10 * steps
    frames = video.recorded_frames
    assert not np.array_equal(frames[3][44:], frames[4][44:])     # in-between frames differ
    r, g, b, alpha = MERGE_ZONE_RGBA                              # shaded over the grey road
    shade = np.array([r, g, b]) * alpha / 255 + 100 * (1 - alpha / 255)
    assert (np.abs(frames[-1][44:] - shade).max(axis=2) <= 2).mean() > 0.005
    video.close()
    clip = VideoFileClip(str(next((tmp_path / "v").glob("*.mp4"))))
    assert clip.fps == 10 and abs(clip.duration - (1 + 10 * steps) / 10) < 0.15
    frame = clip.get_frame(3.25)
    clip.close()
    assert frame.shape == (200, 960, 3)
    assert (np.abs(frame[:44].astype(int) - 235) < 12).all(axis=2).mean() > 0.5   # the band
    with pytest.raises(ValueError, match="frames_per_step"):
        RecordSmoothVideo(gym.make(ENV_ID, render_mode="rgb_array"), str(tmp_path),
                          frames_per_step=0)
    fast = RecordSmoothVideo(gym.make(ENV_ID, render_mode="rgb_array"), str(tmp_path / "w"),
                             lambda e: False, frames_per_step=5, speedup=2.5)   # as RecordVideo
    assert fast.frames_per_sec == 12.5 and fast.episode_trigger(0) is False


def test_the_ego_stays_in_view_to_the_last_frame_and_a_reset_starts_afresh():
    pytest.importorskip("highway_env")
    env = gym.make(ENV_ID, render_mode="rgb_array", config=FAST)
    env.reset(seed=4)
    end = FAST["road"]["length"] - FAST["road"]["x_on"]
    terminated, info, frames = False, {}, []
    while not terminated:
        _, _, terminated, truncated, info = env.step(np.array([0.0], np.float32))
        assert not truncated
        if info["ego"]["x_rel_merge"] > end - 120:               # the last few steps
            frames += env.unwrapped.render_frames(10)
    assert len(frames) > 10
    for frame in frames[:-1]:                                  # the ego drives off the road
        assert ((frame == (50, 200, 0)).all(axis=2)).any(), "the ego is not in view"
    env.reset()
    assert len(env.unwrapped.render_frames(10)) == 1           # nothing from the last episode
