"""A smooth video and three frames of a TPACC ego (tpacc-kdv-0.6) through the on-ramp merge of
TPACC-OnRamp-v0 in mixed traffic (20 % automated, q_on = 700 veh/h), the ego starting on the
on-ramp 150 m upstream of the merge, seed 0.

    python results/onramp_video/make_video.py     # video, frames, meta.json into --out

Writes tpacc-kdv-0.6.mp4 (`envs.video.RecordSmoothVideo`: 10 frames per 1-s step, vehicles
interpolated between steps, played at 2× real time, 20 fps) and tpacc-kdv-0.6_frames.png
(before, in and after the merge zone), each frame with its readout band: t, the ego's speed,
gap, x − x_on and the safe-speed caps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

import gymnasium as gym  # noqa: E402

import tpacc_gym  # noqa: E402, F401  (registers the env)
from tpacc_gym.agents import make_policy  # noqa: E402
from tpacc_gym.envs.video import RecordSmoothVideo  # noqa: E402
from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402

HERE = Path(__file__).resolve().parent
PRESET = "tpacc-kdv-0.6"
CONFIG = {"av_share": 0.2, "q_on": 700.0, "ego_lane": "ramp", "ego_start": [150.0, 150.0],
          "max_steps": 60}


def make(args) -> dict:
    from matplotlib.figure import Figure

    from tpacc_gym.plots import save_figure

    env = gym.make("TPACC-OnRamp-v0", render_mode="rgb_array", config=CONFIG)
    video = RecordSmoothVideo(env, str(args.out), speedup=2.0, name_prefix=PRESET,
                              episode_trigger=lambda e: e == 0)
    policy = make_policy(PRESET)
    obs, info = video.reset(seed=args.seed)
    xs, done = [info["ego"]["x_rel_merge"]], False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = video.step(action.astype(np.float32))
        xs.append(info["ego"]["x_rel_merge"])
        done = terminated or truncated
    frames = list(video.recorded_frames)             # 1 at the reset, then 10 per step
    video.close()
    (args.out / f"{PRESET}-episode-0.mp4").replace(args.out / f"{PRESET}.mp4")
    picks = [int(np.argmin(np.abs(np.array(xs) - x))) for x in (-60.0, 120.0, 400.0)]
    fig = Figure(figsize=(9.6, 6.4), layout="constrained")
    for ax, i in zip(fig.subplots(3, 1), picks, strict=True):
        ax.imshow(frames[min(10 * i, len(frames) - 1)])
        ax.set_axis_off()
    save_figure(fig, args.out / f"{PRESET}_frames.png")
    return {"preset": PRESET, "config": CONFIG, "steps": len(xs) - 1, "frames": len(frames)}


def report(args) -> str:
    return f"{PRESET}.mp4: {(args.out / (PRESET + '.mp4')).stat().st_size} bytes of video"


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, seed=(int, 0, "episode seed"))
    return run_script(parser, argv, "results/onramp_video/make_video.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
