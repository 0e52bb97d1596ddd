"""Videos that play in real time at a watchable frame rate, whatever the control period.

A control env's ``metadata["render_fps"]`` is ``1 / dt``: Gymnasium's ``RecordVideo`` keeps one frame per
control step, so a clip plays in real time. At the default control periods that is 50 fps (20 ms) or 100 fps
(10 ms); at the closed-loop periods (1 ms, 5 ms) it would be 1,000 or 200 fps, a frame rate players drop and a
file 20 times larger than needed. :class:`RealTimeVideo` keeps a frame every ``k``-th step instead, with ``k``
chosen so that the clip runs at about ``fps`` frames per second and still plays in real time; the steps between
are not rendered at all, which also saves their rendering time.
"""

from __future__ import annotations

import math

import gymnasium as gym
from gymnasium.wrappers import RecordVideo

__all__ = ["REAL_TIME_FPS", "RealTimeVideo", "frames_every"]

#: Default frame rate of :class:`RealTimeVideo`.
REAL_TIME_FPS = 50.0


def frames_every(dt: float, fps: float = REAL_TIME_FPS) -> int:
    """Control steps per kept frame for a clip of about ``fps`` frames per second at control period ``dt``.

    Raises
    ------
    ValueError
        If ``dt`` or ``fps`` is not a positive finite number.
    """
    for name, value in (("dt", dt), ("fps", fps)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return max(1, round(1.0 / (fps * dt)))


class RealTimeVideo(RecordVideo):
    """``gymnasium.wrappers.RecordVideo`` that keeps a frame every ``k``-th control step, played in real time.

    Parameters
    ----------
    env : gymnasium.Env
        A control env made with ``render_mode="rgb_array"``; ``env.unwrapped.dt`` is its control period.
    video_folder : str
        Where the clips go (as for ``RecordVideo``).
    fps : float
        The wanted frame rate; the clip's is ``1 / (k dt)`` with ``k = max(1, round(1 / (fps dt)))``, so
        exactly ``fps`` when ``1 / (fps dt)`` is a whole number (50 fps at 1, 5, 10 and 20 ms).
    **kwargs
        ``RecordVideo``'s other arguments (``episode_trigger``, ``step_trigger``, ``video_length`` counts
        kept frames, ``name_prefix``, ``disable_logger``).

    Notes
    -----
    Frames are kept at the reset and after steps ``k, 2k, ...`` of each episode, so an episode of ``N`` steps
    gives ``N // k + 1`` frames. Needs ``moviepy`` (``pip install "decomp_gym[video]"``).
    """

    def __init__(self, env: gym.Env, video_folder: str, *, fps: float = REAL_TIME_FPS, **kwargs) -> None:
        dt = float(env.unwrapped.dt)
        self.frame_every = frames_every(dt, fps)
        self._since_reset = 0
        super().__init__(env, video_folder, fps=1.0 / (self.frame_every * dt), **kwargs)

    def reset(self, **kwargs):
        self._since_reset = 0
        return super().reset(**kwargs)

    def _capture_frame(self) -> None:
        if self._since_reset % self.frame_every == 0:
            super()._capture_frame()
        self._since_reset += 1
