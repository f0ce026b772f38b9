"""The animation's settings (the ``viz`` config group) and what it shows, without matplotlib.

:mod:`flockgp.viz.animation` draws a run's recorded trajectories, by default the flock under the
nominal law beside the flock under the learning law of Theorem 1, eq. (17) (the comparison of
Section 5 of the paper); the settings and the choice of records and panels live here, so that
composing and checking a config imports no matplotlib.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from flockgp.errors import ParameterError, check_choice, check_count, check_positive

__all__ = [
    "AnimationFormat",
    "View",
    "VizConfig",
    "animation_format",
    "animation_panels",
    "ffmpeg_path",
    "frame_indices",
]


class AnimationFormat(str, Enum):
    """The file format of an animation."""

    gif = "gif"  # PillowWriter, always available
    mp4 = "mp4"  # FFMpegWriter, H.264: needs ffmpeg (or the imageio-ffmpeg package)


class View(str, Enum):
    """The frame an animation draws the flocks in."""

    follow = "follow"  # positions relative to each flock's centroid (printed in the panel)
    shared = "shared"  # absolute positions: the drift shows, the formation may be small


@dataclass
class VizConfig:
    """How the animation is drawn (the ``viz`` config group).

    Attributes:
        animate: write ``<run dir>/animation.<format>`` after the run.
        frames: the records shown, picked evenly from the run (all of them if it has fewer).
        fps: frames per second of the video.
        format: gif or mp4 (:class:`AnimationFormat`).
        dpi: pixels per inch.
        member: the batch member drawn (>= 0).
        view: the frame of the drawing (:class:`View`).

    Raises:
        ParameterError: naming the field at fault.
    """

    animate: bool = False
    frames: int = 120
    fps: float = 20.0
    format: AnimationFormat = AnimationFormat.gif
    dpi: int = 80
    member: int = 0
    view: View = View.follow

    def __post_init__(self) -> None:
        self.frames = check_count("frames", self.frames)
        self.fps = check_positive("fps", self.fps)
        self.dpi = check_count("dpi", self.dpi)
        if isinstance(self.member, bool) or not isinstance(self.member, int) or self.member < 0:
            raise ParameterError("member", self.member, "must be an integer >= 0")
        self.format = check_choice("format", self.format, AnimationFormat)
        self.view = check_choice("view", self.view, View)

    def check_run(self, batch: int) -> VizConfig:
        """Refuse, before a run, a ``member`` beyond the batch and an mp4 without ffmpeg.

        Args:
            batch: the run's B (anything but a positive int is left for the run to refuse).

        Returns:
            self.

        Raises:
            ParameterError: ``member`` >= ``batch``, or ``format`` mp4 to animate without
                ffmpeg.
        """
        if isinstance(batch, int) and batch >= 1 and self.member >= batch:  # else sim refuses
            raise ParameterError("member", self.member, f"must be a batch member, 0 to {batch - 1}")
        if self.animate and self.format is AnimationFormat.mp4 and ffmpeg_path() is None:
            raise ParameterError("format", "mp4", "needs ffmpeg: install it or imageio-ffmpeg")
        return self


def frame_indices(records: int, frames: int) -> np.ndarray:
    """``frames`` record indices spread evenly over ``records``, first and last included.

    Args:
        records: R, the number of records.
        frames: the indices wanted; every record where R is smaller.

    Returns:
        The indices (min(frames, R),), int, ascending.
    """
    frames = min(check_count("frames", frames), records)
    return np.floor(np.linspace(0, records - 1, frames) + 0.5).astype(int)


def animation_panels(names) -> list[str]:
    """The runs an animation shows by default.

    Args:
        names: the run's variant names, the main one first.

    Returns:
        ``[main, "nominal"]`` where a nominal variant ran beside the main one (the order of
        the comparison figures), else ``[main]``.
    """
    names = list(names)
    return [names[0], "nominal"] if "nominal" in names[1:] else names[:1]


def animation_format(path, format=None) -> AnimationFormat:
    """The format of an animation written to ``path``.

    Args:
        path: the file to write.
        format: gif or mp4, which the suffix must match; None: the suffix's.

    Returns:
        The :class:`AnimationFormat`.

    Raises:
        ParameterError: ``path``, for a suffix that is not a format or does not match
            ``format``; ``format``, for an unknown one.
    """
    path = Path(path)
    suffix = path.suffix.lstrip(".").lower()
    if format is None:
        return check_choice("path", suffix, AnimationFormat)
    fmt = check_choice("format", format, AnimationFormat)
    if suffix != fmt.value:
        raise ParameterError("path", str(path), f"its suffix does not match format {fmt.value}")
    return fmt


def ffmpeg_path() -> str | None:
    """An ffmpeg executable for mp4.

    Returns:
        ffmpeg on the PATH, else the imageio-ffmpeg package's (``pip install
        imageio-ffmpeg``); None without either.
    """
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return None
