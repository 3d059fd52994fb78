"""Frames and a short video of an ACC and a TPACC ego through the merge of highway-env's world
(TPACC-HighwayMerge-v0, issue "highway-env bridge"), seed 0.

    python results/highway/make_highway.py        # frames, videos, meta.json into --out

Writes <agent>_frames.png (the ego green, other traffic blue: before, in and after the merging
section) and <agent>.mp4 (one frame per 1-s step) for acc-k2-0.6 and tpacc-kdv-0.6.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

from tpacc_gym.agents import make_policy  # noqa: E402
from tpacc_gym.envs.highway_merge import TPACCHighwayMergeEnv  # noqa: E402
from tpacc_gym.experiments.artefacts import result_parser, run_script  # noqa: E402

HERE = Path(__file__).resolve().parent
AGENTS = ("acc-k2-0.6", "tpacc-kdv-0.6")


def episode_frames(preset: str, seed: int) -> tuple[list[np.ndarray], list[float]]:
    """rgb frames of one episode and the ego's x − x_on (m) at each."""
    env = TPACCHighwayMergeEnv(render_mode="rgb_array")
    policy = make_policy(preset)
    obs, info = env.reset(seed=seed)
    frames, xs, done = [env.render()], [info["ego"]["x_rel_merge"]], False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        frames.append(env.render())
        xs.append(info["ego"]["x_rel_merge"])
        done = terminated or truncated
    return frames, xs


def make(args) -> dict:
    from matplotlib.figure import Figure
    from moviepy import ImageSequenceClip

    from tpacc_gym.plots import save_figure

    for preset in AGENTS:
        frames, xs = episode_frames(preset, args.seed)
        picks = [int(np.argmin(np.abs(np.array(xs) - x))) for x in (-150.0, 75.0, 250.0)]
        fig = Figure(figsize=(9, 4.5), layout="constrained")
        for ax, i in zip(fig.subplots(3, 1), picks, strict=True):
            ax.imshow(frames[i])
            ax.set_axis_off()
            ax.set_title(f"{preset}: t = {i} s, ego at x − x_on = {xs[i]:.0f} m", fontsize=9)
        save_figure(fig, args.out / f"{preset}_frames.png")
        ImageSequenceClip(frames, fps=4).write_videofile(str(args.out / f"{preset}.mp4"),
                                                         logger=None)
    return {"agents": list(AGENTS)}


def report(args) -> str:
    return "\n".join(f"{p}: {(args.out / (p + '.mp4')).stat().st_size} bytes of video"
                     for p in AGENTS)


def main(argv=None) -> int:
    parser = result_parser(__doc__, HERE, seed=(int, 0, "episode seed"))
    return run_script(parser, argv, "results/highway/make_highway.py", make, report)


if __name__ == "__main__":
    raise SystemExit(main())
