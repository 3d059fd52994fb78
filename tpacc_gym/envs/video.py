"""Smooth videos of TPACC-OnRamp-v0 episodes: Gymnasium's RecordVideo with `frames_per_step`
frames per 1-s step, the vehicles interpolated between steps (`envs.render.Renderer.frames`).

    env = gym.make("TPACC-OnRamp-v0", render_mode="rgb_array")
    env = RecordSmoothVideo(env, "videos", episode_trigger=lambda e: e == 0)

saves videos/rl-video-episode-0.mp4 at frames_per_step × speedup fps (default 10 fps, real
time). Needs moviepy (the `highway` extra). Everything else (triggers, names, `video_length`,
which counts frames) is Gymnasium's RecordVideo, which holds an episode's frames in memory
until it writes the video: 0.58 MB per frame, so 5.8 MB per step at 10 frames per step (1.1 GB
for a 190-step episode); record shorter episodes (`max_steps`) or set `video_length`.
"""

from __future__ import annotations

from gymnasium.wrappers import RecordVideo


class RecordSmoothVideo(RecordVideo):
    """RecordVideo saving `frames_per_step` interpolated frames per env step, played at
    frames_per_step × speedup frames per second (speedup 1: real time, 1 s of traffic per s).
    The other arguments, positional ones included, are RecordVideo's."""

    def __init__(self, env, video_folder: str, *args, frames_per_step: int = 10,
                 speedup: float = 1.0, **kwargs):
        self.recorded_frames = []            # RecordVideo.__del__ reads it if we raise below
        if (isinstance(frames_per_step, bool) or not isinstance(frames_per_step, int)
                or not 1 <= frames_per_step <= 60):
            raise ValueError(f"frames_per_step = {frames_per_step!r} is outside the allowed "
                             "range: an integer in [1, 60]")
        if isinstance(speedup, bool) or not isinstance(speedup, (int, float)) or not (
                0.1 <= speedup <= 100):
            raise ValueError(f"speedup = {speedup!r} is outside the allowed range [0.1, 100]")
        if not hasattr(env.unwrapped, "render_frames"):
            raise TypeError(f"{type(env.unwrapped).__name__} has no render_frames(n): "
                            "RecordSmoothVideo records TPACC-OnRamp-v0")
        if "fps" in kwargs or len(args) >= 5:
            raise TypeError("RecordSmoothVideo sets fps = frames_per_step × speedup")
        super().__init__(env, video_folder, *args, fps=frames_per_step * speedup, **kwargs)
        self._saved_kwargs.update(frames_per_step=frames_per_step, speedup=speedup)
        self.frames_per_step = frames_per_step

    def _capture_frame(self):
        """Append the frames since the last step (RecordVideo's hook, called after reset and
        after each step while recording)."""
        assert self.recording, "Cannot capture a frame, recording wasn't started."
        self.recorded_frames.extend(self.env.unwrapped.render_frames(self.frames_per_step))
