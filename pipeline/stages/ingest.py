"""ingest: validate photos (or a posed dataset, or extract frames of a video), apply EXIF orientation,
downscale, report rejects."""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from ..dag import StageContext
from ..errors import PipelineError
from ..formats import PosedDataset, load_posed
from ..frames import KeptFrame, VideoStats, extract_sharpest
from ..handoffs import CamerasFile, Ingest
from ..image_files import ImageTooLarge, open_image, reduce_decode, to_8bit
from .spec import Plan, StageSpec

PHOTO_EXTENSIONS = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"}
POINTS_FILE, OBSERVATIONS_FILE = "points.npy", "observations.npy"
"""A posed dataset's sparse points (P, 3) in its world frame and their observations (K, 2), (frame
index, point row), written only where the format has them (COLMAP): the names the poses stage gives
its own, which the frame stage reads from either."""
TRAJECTORY_FILE = "trajectory.json"
"""A posed dataset's own render path (NSVF test_traj.txt), in the dataset's frame, cameras at the
ingest scale (rtrf.cameras format); written only where the dataset ships one."""


def _convert(src: Path, dst_dir: Path, stem: str, max_side: int) -> tuple[dict, str]:
    """Open, verify, orient and downscale one photo; returns its record and a digest of its oriented
    full-size pixels, equal for two files that hold the same picture (raises on a bad file)."""
    with open_image(src) as probe:
        probe.verify()
    with open_image(src) as img:
        stored = img.size
        reduce_decode(img, max_side)  # a huge JPEG: decoded at a reduced scale (img.size shrinks)
        img.load()
        exif = img.getexif()
        orientation = int(exif.get(0x0112, 1)) if exif else 1
        oriented = ImageOps.exif_transpose(img)
        original = stored[::-1] if orientation in (5, 6, 7, 8) else stored  # those EXIF rotations swap W, H
        rgb = to_8bit(oriented).convert("RGB")
        digest = hashlib.sha256(repr(rgb.size).encode() + rgb.tobytes()).hexdigest()
        scale = min(1.0, max_side / max(original))
        if scale < 1.0:
            rgb = rgb.resize(
                (max(1, round(original[0] * scale)), max(1, round(original[1] * scale))), Image.Resampling.LANCZOS
            )
        out = dst_dir / f"{stem}.jpg"
        exif_bytes = oriented.getexif().tobytes() if exif else b""
        if src.suffix.lower() in (".jpg", ".jpeg") and scale == 1.0 and orientation == 1 and img.mode == "RGB":
            shutil.copyfile(src, out)  # untouched JPEG: keep its bytes (and EXIF focal) exactly
        else:
            rgb.save(out, quality=95, exif=exif_bytes)
    return {
        "name": stem,
        "file": f"images/{out.name}",
        "source": src.name,
        "width": rgb.width,
        "height": rgb.height,
        "original_size": list(original),
        "exif_orientation": orientation,
        "downscaled": scale < 1.0,
    }, digest


def ingest_photos(source: Path, out: Path, max_side: int, min_images: int, log) -> dict:
    if not source.is_dir():
        raise PipelineError(f"{source}: not a folder of photos", "pass a folder of images or a posed dataset")
    files = sorted(p for p in source.iterdir() if p.is_file() and not p.name.startswith("."))
    images_dir = out / "images"
    images_dir.mkdir()
    accepted, rejected, skipped, seen = [], [], [], {}
    used_stems: set[str] = set()
    for f in files:
        if f.suffix.lower() not in PHOTO_EXTENSIONS:
            skipped.append(f.name)
            continue
        stem = f.stem
        while stem in used_stems:
            stem += "_"
        try:
            rec, digest = _convert(f, images_dir, stem, max_side)
        except ImageTooLarge as e:
            rejected.append({"file": f.name, "reason": f"too large to read: {e}"})
            continue
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
            rejected.append({"file": f.name, "reason": f"unreadable image ({type(e).__name__}: {e})"})
            continue
        if digest in seen:  # the same picture twice (a copy, or the same photo re-saved in another format)
            (out / rec["file"]).unlink()
            rejected.append({"file": f.name, "reason": f"duplicate of {seen[digest]} (kept that one)"})
            continue
        seen[digest] = f.name
        used_stems.add(stem)
        accepted.append(rec)
    if skipped:
        log(f"skipped {len(skipped)} non-image file(s): {', '.join(skipped[:10])}")
    for r in rejected:
        log(f"rejected {r['file']}: {r['reason']}")
    if not files:
        raise PipelineError(f"{source}: the folder is empty", "put the photos of one scene in it")
    if len(accepted) < min_images:
        detail = "; ".join(f"{r['file']}: {r['reason']}" for r in rejected[:5])
        raise PipelineError(
            f"{source}: {len(accepted)} usable photo(s), at least {min_images} are needed"
            + (f" ({len(rejected)} rejected: {detail})" if rejected else "")
            + (f" ({len(skipped)} non-image files skipped)" if skipped else ""),
            "add more overlapping photos of the scene (10 or more work best)",
        )
    sizes = {(a["width"], a["height"]) for a in accepted}
    if len(sizes) > 1:
        log(f"note: {len(sizes)} different image sizes; structure from motion gives each size its own camera")
    Ingest("photos", accepted, rejected, max_side, skipped_non_images=skipped).save(out)
    log(f"{len(accepted)} photos accepted, {len(rejected)} rejected, {len(skipped)} non-image files skipped")
    return {"kind": "photos", "accepted": len(accepted), "rejected": len(rejected), "skipped": len(skipped)}


VIDEO_JPEG_QUALITY = 95
BLURRY_FRACTION = 0.3
"""A kept video frame whose sharpness is below this fraction of the kept frames' median is named in the log."""


def _frame_record(frame: KeptFrame, file: str, source: Path) -> dict:
    """ingest.json's record of one kept video frame written to `file` (relative to the entry)."""
    h, w = frame.rgb.shape[:2]
    return {
        "name": Path(file).stem,
        "file": file,
        "source": f"{source.name}@{frame.time_s:.2f}s",
        "width": w,
        "height": h,
        "original_size": list(frame.original_size),
        "exif_orientation": 1,
        "downscaled": (w, h) != tuple(frame.original_size),
        "frame_index": frame.index,
        "time_s": round(frame.time_s, 6),
        "sharpness": round(frame.sharpness, 3),
    }


def _log_video_stats(source: Path, stats: VideoStats, fps: float, max_side: int, log) -> None:
    """What was read and kept, the sharpness ranges, and notes on a rate that chooses nothing or a
    file that decodes short."""
    rate = f"{stats.container_fps:g} fps" if stats.container_fps else "frame rate not declared"
    log(
        f"video {source.name}: read {stats.frames_read} frames ({stats.size[0]}x{stats.size[1]}, {rate}, "
        f"{stats.duration_s:.2f} s); kept {stats.frames_kept}, the sharpest of each {1 / fps:.3g} s window "
        f"(ingest.video_fps = {fps:g})"
    )
    log(
        f"sharpness (variance of the Laplacian, grey levels^2, frames at most {max_side} px): kept frames "
        f"{stats.sharpness_kept[0]:.1f} to {stats.sharpness_kept[1]:.1f}, all frames "
        f"{stats.sharpness_all[0]:.1f} to {stats.sharpness_all[1]:.1f}"
    )
    if stats.container_fps and fps >= stats.container_fps:
        log(
            f"note: ingest.video_fps = {fps:g} is not below the video's {stats.container_fps:g} fps, "
            f"so every frame is kept and none is chosen for sharpness"
        )
    if stats.declared_frames and stats.frames_read < 0.9 * stats.declared_frames:
        log(
            f"note: the file declares {stats.declared_frames} frames but only {stats.frames_read} could be "
            f"decoded (a truncated or damaged file?)"
        )


def _blurry_frames(records: list[dict], kept_scores, log) -> list[str]:
    """The names of the kept frames below BLURRY_FRACTION of the kept frames' median sharpness, logged."""
    median = float(np.median(kept_scores))
    blurry = [r["name"] for r in records if r["sharpness"] < BLURRY_FRACTION * median]
    if blurry:
        log(
            f"note: {len(blurry)} kept frame(s) are much blurrier than the others (sharpness below "
            f"{BLURRY_FRACTION:.0%} of the median {median:.1f}): {', '.join(blurry[:10])}"
        )
    return blurry


def _require_frames(source: Path, n_kept: int, stats: VideoStats, fps: float, min_images: int) -> None:
    """Raise PipelineError, with the rate or the longer video that would help, when fewer than
    `min_images` frames were kept."""
    if n_kept >= min_images:
        return
    if stats.frames_kept >= stats.frames_read:
        hint = "film a longer video (every decoded frame was already kept)"
    else:
        wanted = max(2 * fps, 1.5 * min_images / max(stats.duration_s, 1e-3))
        hint = (
            f"raise the rate ingest.video_fps (now {fps:g}; e.g. --set ingest.video_fps={wanted:.3g}) "
            "or film a longer video"
        )
    raise PipelineError(
        f"{source}: {n_kept} frame(s) kept from {stats.frames_read} read ({stats.duration_s:.2f} s of "
        f"video at ingest.video_fps = {fps:g}), at least {min_images} are needed",
        hint,
    )


def ingest_video(source: Path, out: Path, fps: float, max_side: int, min_images: int, log) -> dict:
    """The sharpest frame of each 1 / `fps` seconds of the video `source` (pipeline.frames), downscaled
    to `max_side` pixels, as out/images/frame_NNNNN.jpg (NNNNN: frame number in the video) with
    out/ingest.json records like the photos' (plus time_s, frame_index, sharpness)."""
    images_dir = out / "images"
    images_dir.mkdir()
    records: list[dict] = []

    def write(frame: KeptFrame) -> None:
        dst = images_dir / f"frame_{frame.index:05d}.jpg"
        Image.fromarray(frame.rgb).save(dst, quality=VIDEO_JPEG_QUALITY)
        records.append(_frame_record(frame, f"images/{dst.name}", source))

    stats = extract_sharpest(source, fps, max_side, write)
    _log_video_stats(source, stats, fps, max_side, log)
    blurry = _blurry_frames(records, stats.kept_scores, log)
    _require_frames(source, len(records), stats, fps, min_images)
    video = {
        "file": source.name,
        "frames_read": stats.frames_read,
        "frames_kept": stats.frames_kept,
        "video_fps": fps,
        "container_fps": stats.container_fps,
        "declared_frames": stats.declared_frames,
        "duration_s": stats.duration_s,
        "size": list(stats.size),
        "sharpness_kept": list(stats.sharpness_kept),
        "sharpness_all": list(stats.sharpness_all),
        "blurry": blurry,
    }
    Ingest("video", records, [], max_side, skipped_non_images=[], video=video).save(out)
    return {"kind": "video", "accepted": len(records), "frames_read": stats.frames_read, "rejected": 0, "skipped": 0}


def _copy_posed(
    ds: PosedDataset, images_dir: Path, max_side: int
) -> tuple[list[int], list[str], list[float], list[dict]]:
    """Decode every image of `ds` (a loader reads only headers) and write it to `images_dir`,
    downscaled to `max_side`: (indices of the frames written, their files relative to the entry,
    their scales, a {"file", "reason"} record of each frame whose image does not decode)."""
    keep, files, scales, rejected = [], [], [], []
    cams = ds.cameras
    for i, (name, f) in enumerate(zip(ds.names, ds.files)):
        w, h = int(cams.width[i]), int(cams.height[i])
        scale = min(1.0, max_side / max(w, h))
        dst = images_dir / (name.replace("/", "__") + f.suffix.lower())
        try:
            with open_image(f) as img:
                reduce_decode(img, max_side)
                img.load()
                if scale < 1.0:
                    img.resize((round(w * scale), round(h * scale)), Image.Resampling.LANCZOS).save(dst)
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:  # ImageTooLarge is a ValueError
            rejected.append({"file": str(f), "reason": f"unreadable image ({type(e).__name__}: {e})"})
            continue
        if scale == 1.0:
            shutil.copyfile(f, dst)
        keep.append(i)
        files.append(f"images/{dst.name}")
        scales.append(scale)
    return keep, files, scales, rejected


def ingest_posed(source: Path, fmt: str, out: Path, max_side: int, min_images: int, log) -> dict:
    ds = load_posed(source, fmt)
    images_dir = out / "images"
    images_dir.mkdir()
    keep, files, scales, rejected = _copy_posed(ds, images_dir, max_side)
    for r in rejected:
        log(f"rejected {r['file']}: {r['reason']}; the frame is left out")
    if len(keep) < min_images:
        raise PipelineError(
            f"{source}: {len(keep)} posed images"
            + (f" with a readable image ({len(rejected)} unreadable, first {rejected[0]['file']})" if rejected else "")
            + f", at least {min_images} are needed",
            "replace the damaged image files" if rejected else "add frames to the dataset",
        )
    if rejected:
        ds = ds.subset(keep)
    cams = ds.cameras.resized(np.array(scales))
    extra = {
        "format": ds.format,
        "split": ds.split,
        "background": ds.background,
        "aabb": None if ds.aabb is None else ds.aabb.tolist(),
        "near_far": ds.near_far,
        "times": None if ds.times is None else ds.times.tolist(),
        "stems": ds.stems,
        "skipped": ds.skipped,
        "notes": ds.notes,
    }
    CamerasFile(ds.names, cams, files, **extra).save(out / CamerasFile.FILE)
    if ds.points is not None and len(ds.points):  # the frame stage's box and the depth loss, as for photos
        np.save(out / POINTS_FILE, ds.points)
        np.save(out / OBSERVATIONS_FILE, ds.observations)
        log(f"{len(ds.points)} sparse points, {len(ds.observations)} observations in the kept frames")
    if ds.trajectory is not None:  # the dataset's own render path (NSVF test_traj.txt), same frame and scaling
        traj = ds.trajectory
        traj = traj.resized(np.minimum(1.0, max_side / np.maximum(traj.width, traj.height)))
        CamerasFile(
            [f"traj_{i:04d}" for i in range(len(traj))],
            traj,
            format=ds.format,
            source="the dataset's render path",
            posed=False,
        ).save(out / TRAJECTORY_FILE)
    for line in ds.skipped[:5] + ds.notes[:5]:
        log(line)
    Ingest(
        "posed",
        [{"name": n, "file": f} for n, f in zip(ds.names, files)],
        rejected,
        max_side,
        format=ds.format,
        skipped_entries=ds.skipped,
    ).save(out)
    log(f"{ds.format} dataset: {len(ds)} posed images ({', '.join(sorted(set(ds.split) - {''})) or 'no split'})")
    return {
        "kind": "posed",
        "format": ds.format,
        "accepted": len(ds),
        "skipped": len(ds.skipped),
        "rejected": len(rejected),
    }


@dataclass
class IngestStageConfig:
    """What ingest reads: the input kind and `pipeline.config.IngestConfig` (video_fps only for a
    video, None otherwise and left out of the cache key, so other inputs' keys do not hold it)."""

    kind: str
    max_side: int
    min_images: int
    video_fps: float | None = None

    @classmethod
    def of(cls, plan: Plan) -> IngestStageConfig:
        c = plan.config.ingest
        return cls(plan.kind, c.max_side, c.min_images, c.video_fps if plan.kind == "video" else None)

    def key(self) -> dict:
        return {k: v for k, v in asdict(self).items() if not (k == "video_fps" and v is None)}


def run_ingest(ctx: StageContext, cfg: IngestStageConfig) -> dict:
    if cfg.kind == "video":
        return ingest_video(ctx.source, ctx.out, cfg.video_fps, cfg.max_side, cfg.min_images, ctx.log)
    if cfg.kind == "photos":
        return ingest_photos(ctx.source, ctx.out, cfg.max_side, cfg.min_images, ctx.log)
    return ingest_posed(ctx.source, cfg.kind, ctx.out, cfg.max_side, cfg.min_images, ctx.log)


# version 4: 16-bit grey photos scaled to 8 bit (not clipped); a posed dataset's damaged images left out
# version 5: a posed dataset's sparse points and observations (COLMAP)
SPEC = StageSpec(
    "ingest",
    5,
    lambda plan: [],
    IngestStageConfig.of,
    run_ingest,
    outputs=("ingest.json", "images", CamerasFile.FILE, TRAJECTORY_FILE, POINTS_FILE, OBSERVATIONS_FILE),
    libraries=lambda plan: ["pillow"] + (["opencv-contrib-python-headless"] if plan.kind == "video" else []),
    hashes_source=True,
)
