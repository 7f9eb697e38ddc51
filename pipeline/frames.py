"""Video input: read a video with OpenCV and keep the sharpest frame of each time window.

The video is cut into windows of ``1 / fps`` seconds (window k covers ``[k / fps, (k + 1) / fps)``
of the video's timeline); of the frames decoded inside one window, the one with the largest
sharpness is kept. Sharpness is the variance of the Laplacian of the grey image,
``cv2.Laplacian(gray, cv2.CV_64F).var()``, measured after the frame is downscaled to ``max_side``
(what structure from motion will see), in squared grey levels of the 0-255 scale. It is only
comparable between frames of the same size showing about the same content, which is what the
frames of one short window are.

The selection (``window_index``, ``select_sharpest``, ``sharpness``) is pure; ``extract_sharpest``
streams a file through it, holding at most one candidate frame in memory, and hands each kept frame
to a callback as soon as its window closes.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import PipelineError

VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
"""File name endings read as video input (compared case-insensitively)."""

_WINDOW_EPS = 1e-6
"""Timestamps are floats (milliseconds / 1000): a frame at exactly k / fps seconds, give or take this
fraction of a window, belongs to window k."""


def is_video_file(path: Path) -> bool:
    """True when `path` names a file with a video extension (VIDEO_EXTENSIONS, any case)."""
    return Path(path).suffix.lower() in VIDEO_EXTENSIONS


def sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of the image's grey levels; larger is sharper.

    image: (H, W) grey or (H, W, 3) colour, uint8 (0-255) or float (0-1, scaled to 0-255).
    Colour is converted with OpenCV's BGR weights; for RGB input the grey differs slightly, which
    does not change the ranking of frames of one video. Returns squared grey levels (0-255 scale).
    """
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.round(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return float(cv2.Laplacian(gray, cv2.CV_64F).var())


def window_index(time_s: float, fps: float) -> int:
    """The window a frame shown at `time_s` seconds belongs to, at `fps` kept frames per second:
    floor(time_s * fps), so window k covers [k / fps, (k + 1) / fps) seconds."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return int(math.floor(time_s * fps + _WINDOW_EPS))


def select_sharpest(times_s: Sequence[float], scores: Sequence[float], fps: float) -> list[int]:
    """Indices (into `times_s`) of the sharpest frame of each window, in window order.

    times_s: each frame's timestamp in seconds; scores: its sharpness (any unit, larger is
    sharper); fps: windows per second of video (window length 1 / fps seconds). Windows that hold
    no frame are skipped; on a tie the earlier frame wins.
    """
    if len(times_s) != len(scores):
        raise ValueError(f"{len(times_s)} timestamps but {len(scores)} scores")
    best: dict[int, int] = {}
    for i, (t, s) in enumerate(zip(times_s, scores)):
        w = window_index(float(t), fps)
        if w not in best or s > scores[best[w]]:
            best[w] = i
    return [best[w] for w in sorted(best)]


def downscale(image: np.ndarray, max_side: int) -> np.ndarray:
    """`image` (H, W, C) resized with area averaging so that its longer side is at most `max_side`
    pixels (aspect kept, each side at least 1 pixel); returned unchanged when already small enough."""
    import cv2

    h, w = image.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    if scale >= 1.0:
        return image
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


@dataclass
class KeptFrame:
    """One frame kept from a video.

    index: frame number in decoding order (0-based). time_s: its timestamp, seconds from the start.
    window: window_index(time_s, fps). sharpness: Laplacian variance after downscaling (squared grey
    levels). rgb: (H, W, 3) uint8 RGB, downscaled to max_side. original_size: (width, height) as
    decoded, pixels.
    """

    index: int
    time_s: float
    window: int
    sharpness: float
    rgb: np.ndarray
    original_size: tuple[int, int]


@dataclass
class VideoStats:
    """What `extract_sharpest` read.

    frames_read: frames decoded. frames_kept: frames handed to the callback (one per non-empty
    window). container_fps: the frame rate the file declares (frames per second; 0 when it declares
    none). declared_frames: the frame count the file declares (0 when unknown). duration_s: timestamp
    of the last frame read plus one frame interval, seconds. size: (width, height) of the decoded
    frames, pixels. sharpness_all / sharpness_kept: (min, max) Laplacian variance of all frames read /
    of the kept ones (squared grey levels). kept_scores: the kept frames' sharpness, in time order.
    """

    frames_read: int = 0
    frames_kept: int = 0
    container_fps: float = 0.0
    declared_frames: int = 0
    duration_s: float = 0.0
    size: tuple[int, int] = (0, 0)
    sharpness_all: tuple[float, float] = (math.inf, -math.inf)
    sharpness_kept: tuple[float, float] = (math.inf, -math.inf)
    kept_scores: list[float] = field(default_factory=list)


@contextlib.contextmanager
def _quiet_ffmpeg():
    """FFmpeg's own messages ("moov atom not found", ...) off while OpenCV reads; errors are
    reported as PipelineError instead."""
    key = "OPENCV_FFMPEG_LOGLEVEL"
    old = os.environ.get(key)
    os.environ[key] = "-8"  # AV_LOG_QUIET
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


def _range(r: tuple[float, float], value: float) -> tuple[float, float]:
    return (min(r[0], value), max(r[1], value))


def extract_sharpest(path: Path, fps: float, max_side: int, on_frame: Callable[[KeptFrame], None]) -> VideoStats:
    """Decode the video at `path` frame by frame and call `on_frame` with the sharpest frame of
    each window of 1 / `fps` seconds (see the module docstring), in time order.

    Frames are downscaled to `max_side` pixels (longer side) before their sharpness is measured.
    Timestamps come from the container (CAP_PROP_POS_MSEC); where it gives none that increase,
    frame number / declared frame rate is used. Raises PipelineError naming the file when OpenCV
    cannot open it or decodes no frame from it.
    """
    import cv2

    path = Path(path)
    stats = VideoStats()
    with _quiet_ffmpeg():
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise PipelineError(
                    f"{path}: cannot be read as a video (OpenCV/FFmpeg could not open it)",
                    "check that the file is a complete video that plays, or re-encode it, e.g. "
                    "ffmpeg -i input -c:v libx264 -pix_fmt yuv420p clip.mp4",
                )
            declared = cap.get(cv2.CAP_PROP_FPS)
            stats.container_fps = float(declared) if declared and math.isfinite(declared) and declared > 0 else 0.0
            count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            stats.declared_frames = int(count) if count and math.isfinite(count) and count > 0 else 0
            candidate: KeptFrame | None = None
            last_t = -math.inf

            def emit(frame: KeptFrame) -> None:
                stats.frames_kept += 1
                stats.sharpness_kept = _range(stats.sharpness_kept, frame.sharpness)
                stats.kept_scores.append(frame.sharpness)
                on_frame(frame)

            index = 0
            while True:
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    break
                t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                if not (math.isfinite(t) and t > last_t) and stats.container_fps > 0:
                    t = index / stats.container_fps
                elif not (math.isfinite(t) and t > last_t):
                    t = last_t + 1e-3 if last_t > -math.inf else 0.0
                last_t = t
                h, w = bgr.shape[:2]
                stats.size = (w, h)
                small = downscale(bgr, max_side)
                score = sharpness(small)
                stats.sharpness_all = _range(stats.sharpness_all, score)
                win = window_index(t, fps)
                if candidate is not None and win != candidate.window:
                    emit(candidate)
                    candidate = None
                if candidate is None or score > candidate.sharpness:
                    candidate = KeptFrame(index, t, win, score, cv2.cvtColor(small, cv2.COLOR_BGR2RGB), (w, h))
                index += 1
                stats.frames_read = index
            if candidate is not None:
                emit(candidate)
        finally:
            cap.release()
    if stats.frames_read == 0:
        raise PipelineError(
            f"{path}: no frame could be decoded from the video",
            "check that the file is a complete video that plays, or re-encode it, e.g. "
            "ffmpeg -i input -c:v libx264 -pix_fmt yuv420p clip.mp4",
        )
    interval = 1.0 / stats.container_fps if stats.container_fps > 0 else 0.0
    stats.duration_s = last_t + interval
    return stats
