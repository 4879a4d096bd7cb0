"""History-only model inputs.

:class:`WindowInput` is everything a prompt may show: images and trajectories up to and including
the analysis frame. It is built by :func:`ccot.labels.windows.window_input`, which only ever reads
frames <= t, and it is the only type :mod:`ccot.labels.prompt` accepts. Ground-truth targets come
from :class:`ccot.labels.windows.Window` (history and future) and never reach the prompt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class CameraImage:
    time_offset_s: float  # [s] relative to the analysis time, <= 0
    camera: str  # e.g. "Camera_Front"
    path: str  # image file path


@dataclass(frozen=True)
class ActorHistory:
    actor_id: int
    category: str
    xy: npt.NDArray[np.float64]  # (H, 2) [m] ego frame at t; NaN where the actor was absent


@dataclass(frozen=True)
class WindowInput:
    """What the model sees for one window (history only)."""

    scenario: str
    scenario_type: str
    agent: str
    frame: int  # analysis frame number (file-name numbering)
    history_times_s: npt.NDArray[np.float64]  # (H,) [s] offsets, e.g. -1.5 ... 0.0
    ego_xy: npt.NDArray[np.float64]  # (H, 2) [m] ego positions in the ego frame at t (last row = 0, 0)
    ego_speed_mps: float  # [m/s] at the analysis frame
    actors: tuple[ActorHistory, ...]  # vehicles within the configured radius at t
    images: tuple[CameraImage, ...]  # time-major: for each sampled time, the front cameras

    def __post_init__(self) -> None:
        if np.any(self.history_times_s > 1e-9):
            raise ValueError(f"WindowInput for {self.scenario} frame {self.frame} holds future times {self.history_times_s}")
        if any(img.time_offset_s > 1e-9 for img in self.images):
            raise ValueError(f"WindowInput for {self.scenario} frame {self.frame} holds a future image")
