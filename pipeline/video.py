"""MP4 videos that play everywhere (H.264, yuv420p), their probing, and depth colouring.

Encoding follows the capture notes ("Video"): imageio's ffmpeg writer with libx264, yuv420p,
macro_block_size=2, quality=None and an explicit `-crf`, `-preset medium`, `-movflags +faststart`;
frames are cropped to even width and height (libx264 with yuv420p refuses odd sizes, and the
default macro block of 16 would silently resize).

No system ffmpeg or ffprobe is needed: imageio-ffmpeg ships an ffmpeg binary only (no ffprobe),
so `probe_video` runs that binary with `-i` and parses the stream line of its stderr, and counts
frames with `imageio_ffmpeg.count_frames_and_secs` (which decodes the whole file).
"""

from __future__ import annotations

import os
import re
import subprocess
from collections.abc import Iterable
from pathlib import Path

import numpy as np


def _to_uint8_frame(frame) -> np.ndarray:
    """(H, W, 3) uint8 from uint8 or float 0..1 (H, W, 3) / (H, W) / (H, W, 4), cropped to even size."""
    if hasattr(frame, "detach"):
        frame = frame.detach().cpu().numpy()
    arr = np.asarray(frame)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise ValueError(f"a frame must be (H, W, 3), got shape {arr.shape}")
    arr = arr[:, :, :3]
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.floating):
            raise ValueError(f"a frame must be uint8 or float in 0..1, got dtype {arr.dtype}")
        arr = np.round(np.clip(np.nan_to_num(arr), 0.0, 1.0) * 255.0).astype(np.uint8)
    h, w = arr.shape[0] - arr.shape[0] % 2, arr.shape[1] - arr.shape[1] % 2
    if h < 2 or w < 2:
        raise ValueError(f"a frame must be at least 2x2 pixels, got {arr.shape[1]}x{arr.shape[0]}")
    return np.ascontiguousarray(arr[:h, :w])


def write_video(path: str | Path, frames: Iterable, fps: float = 30, crf: int = 18) -> Path:
    """Encode frames to an H.264 yuv420p MP4 at `path`.

    frames: iterable of (H, W, 3) images, uint8 or float in 0..1 (greyscale (H, W) is repeated
    to 3 channels); each is cropped to even width and height (the last row/column dropped), and
    all must share one size. fps: frames per second; crf: x264 constant rate factor (0-51, lower
    is better; 18 is visually lossless).
    The file is written to a temporary name in the same folder and renamed at the end, so an
    error (from the encoder or raised by the iterator) leaves no file at `path`; an existing file
    at `path` is kept until the new one is complete. Raises ValueError when there are no frames.
    Returns `path`.
    """
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix or '.mp4'}")
    writer = None
    size = None
    n = 0
    try:
        for frame in frames:
            img = _to_uint8_frame(frame)
            if size is None:
                size = img.shape[:2]
                writer = imageio.get_writer(
                    str(tmp),
                    format="FFMPEG",
                    mode="I",
                    fps=fps,
                    codec="libx264",
                    quality=None,
                    pixelformat="yuv420p",
                    macro_block_size=2,
                    output_params=["-crf", str(int(crf)), "-preset", "medium", "-movflags", "+faststart"],
                )
            elif img.shape[:2] != size:
                raise ValueError(
                    f"frame {n} is {img.shape[1]}x{img.shape[0]} after cropping, "
                    f"frame 0 was {size[1]}x{size[0]}: all frames must share one size"
                )
            writer.append_data(img)
            n += 1
        if writer is None:
            raise ValueError(f"no frames to write to {path}")
        writer.close()
        writer = None
        os.replace(tmp, path)
    finally:
        if writer is not None:
            try:
                writer.close()
            except Exception:  # the original error matters more
                pass
        if tmp.exists():
            tmp.unlink()
    return path


_STREAM_RE = re.compile(r"Stream #\S+.*?: Video: (?P<codec>[A-Za-z0-9_]+)(?P<rest>.*)")
_SIZE_RE = re.compile(r"^(?P<w>\d+)x(?P<h>\d+)\b")
_FPS_RE = re.compile(r"(?P<fps>\d+(?:\.\d+)?(?:k)?) fps")


def probe_video(path: str | Path) -> dict:
    """Codec, pixel format, size, frame count and frame rate of a video's first video stream.

    Runs imageio-ffmpeg's bundled ffmpeg (`ffmpeg -hide_banner -i path`; there is no ffprobe)
    and parses the stream line, e.g.
    "Stream #0:0[0x1](und): Video: h264 (High) (avc1 / 0x31637661), yuv420p(progressive), 64x48, ..., 30 fps, ...";
    `frames` comes from `imageio_ffmpeg.count_frames_and_secs` (a full decode).
    Returns {"codec": str, "pix_fmt": str, "width": int, "height": int, "frames": int,
    "fps": float, "seconds": float}. Raises FileNotFoundError / ValueError when the file is
    missing or holds no video stream.
    """
    import imageio_ffmpeg

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no video at {path}")
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    proc = subprocess.run([exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True, errors="replace")
    line = None
    for candidate in proc.stderr.splitlines():
        m = _STREAM_RE.search(candidate)
        if m:
            line = m
            break
    if line is None:
        raise ValueError(f"ffmpeg found no video stream in {path}:\n{proc.stderr.strip()[-2000:]}")
    rest = line.group("rest")
    # the pixel format is the first comma-separated field after the codec description
    fields = _split_top_level(rest.lstrip(" ,"))
    pix_fmt = fields[1].split("(")[0].strip() if len(fields) > 1 else ""
    size = next((m for m in (_SIZE_RE.match(f) for f in fields[2:]) if m), None)
    fps_m = _FPS_RE.search(rest)
    fps = 0.0
    if fps_m:
        text = fps_m.group("fps")
        fps = float(text[:-1]) * 1000 if text.endswith("k") else float(text)
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(path))
    return {
        "codec": line.group("codec"),
        "pix_fmt": pix_fmt,
        "width": int(size.group("w")) if size else 0,
        "height": int(size.group("h")) if size else 0,
        "frames": int(n_frames),
        "fps": fps,
        "seconds": float(seconds),
    }


def _split_top_level(text: str) -> list[str]:
    """Split on commas that are not inside parentheses: 'h264 (High) (a, b), yuv420p(tv, bt709)'."""
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth = max(0, depth - 1)
        if ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur).strip())
    return parts


def colorize_depth(depth, near: float, far: float, cmap: str = "turbo") -> np.ndarray:
    """Colour a depth map with a perceptual colour map.

    depth: (H, W) world units (array or tensor); depths are clipped to [near, far] and mapped
    linearly so `near` gets the map's first colour (turbo: dark blue) and `far` its last (turbo:
    dark red). Non-finite depth (inf, NaN) and depth <= 0 count as invalid and are black.
    cmap: a matplotlib colour map name ("turbo", "viridis", ...). Returns (H, W, 3) uint8.
    """
    from matplotlib import colormaps

    if hasattr(depth, "detach"):
        depth = depth.detach().cpu().numpy()
    d = np.asarray(depth, np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {d.shape}")
    if not far > near:
        raise ValueError(f"far must be greater than near, got near={near}, far={far}")
    valid = np.isfinite(d) & (d > 0)
    t = np.clip((np.where(valid, d, near) - near) / (far - near), 0.0, 1.0)
    rgb = colormaps[cmap](t)[..., :3]
    out = np.round(rgb * 255.0).astype(np.uint8)
    out[~valid] = 0
    return out
