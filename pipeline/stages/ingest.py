"""ingest: validate photos (or a posed dataset), apply EXIF orientation, downscale, report rejects."""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from rtrf.cameras import save_cameras_json

from ..errors import PipelineError
from ..formats import load_posed

PHOTO_EXTENSIONS = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"}


def _convert(src: Path, dst_dir: Path, stem: str, max_side: int) -> dict:
    """Open, verify, orient and downscale one photo; returns its record (raises on a bad file)."""
    with Image.open(src) as probe:
        probe.verify()
    with Image.open(src) as img:
        img.load()
        exif = img.getexif()
        orientation = int(exif.get(0x0112, 1)) if exif else 1
        oriented = ImageOps.exif_transpose(img)
        original = oriented.size
        rgb = oriented.convert("RGB")
        scale = min(1.0, max_side / max(rgb.size))
        if scale < 1.0:
            rgb = rgb.resize((max(1, round(rgb.width * scale)), max(1, round(rgb.height * scale))),
                             Image.Resampling.LANCZOS)
        out = dst_dir / f"{stem}.jpg"
        exif_bytes = oriented.getexif().tobytes() if exif else b""
        if src.suffix.lower() in (".jpg", ".jpeg") and scale == 1.0 and orientation == 1 and img.mode == "RGB":
            shutil.copyfile(src, out)  # untouched JPEG: keep its bytes (and EXIF focal) exactly
        else:
            rgb.save(out, quality=95, exif=exif_bytes)
    return {"name": stem, "file": f"images/{out.name}", "source": src.name, "width": rgb.width,
            "height": rgb.height, "original_size": list(original), "exif_orientation": orientation,
            "downscaled": scale < 1.0}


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
        digest = hashlib.sha256(f.read_bytes()).hexdigest()
        if digest in seen:
            rejected.append({"file": f.name, "reason": f"duplicate of {seen[digest]} (kept that one)"})
            continue
        stem = f.stem
        while stem in used_stems:
            stem += "_"
        try:
            rec = _convert(f, images_dir, stem, max_side)
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
            rejected.append({"file": f.name, "reason": f"unreadable image ({type(e).__name__}: {e})"})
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
            "add more overlapping photos of the scene (10 or more work best)")
    sizes = {(a["width"], a["height"]) for a in accepted}
    if len(sizes) > 1:
        log(f"note: {len(sizes)} different image sizes; each size gets its own camera")
    summary = {"kind": "photos", "images": accepted, "rejected": rejected, "skipped_non_images": skipped,
               "max_side": max_side}
    (out / "ingest.json").write_text(json.dumps(summary, indent=1))
    log(f"{len(accepted)} photos accepted, {len(rejected)} rejected, {len(skipped)} non-image files skipped")
    return {"kind": "photos", "accepted": len(accepted), "rejected": len(rejected), "skipped": len(skipped)}


def ingest_posed(source: Path, fmt: str, out: Path, max_side: int, min_images: int, log) -> dict:
    ds = load_posed(source, fmt)
    if len(ds) < min_images:
        raise PipelineError(f"{source}: {len(ds)} posed images, at least {min_images} are needed",
                            "add frames to the dataset")
    images_dir = out / "images"
    images_dir.mkdir()
    files, cams = [], ds.cameras
    scales = np.ones(len(ds))
    for i, (name, f) in enumerate(zip(ds.names, ds.files)):
        safe = name.replace("/", "__")
        w, h = int(cams.width[i]), int(cams.height[i])
        scale = min(1.0, max_side / max(w, h))
        dst = images_dir / (safe + f.suffix.lower())
        if scale < 1.0:
            with Image.open(f) as img:
                img.resize((round(w * scale), round(h * scale)), Image.Resampling.LANCZOS).save(dst)
        else:
            shutil.copyfile(f, dst)
        scales[i] = scale
        files.append(f"images/{dst.name}")
    cams = cams.resized(scales)
    extra = {"format": ds.format, "split": ds.split, "background": ds.background,
             "aabb": None if ds.aabb is None else ds.aabb.tolist(), "near_far": ds.near_far,
             "times": None if ds.times is None else ds.times.tolist(),
             "stems": ds.stems, "skipped": ds.skipped, "notes": ds.notes}
    save_cameras_json(out / "cameras.json", ds.names, cams, files, extra)
    for line in ds.skipped[:5] + ds.notes[:5]:
        log(line)
    summary = {"kind": "posed", "format": ds.format, "images": [{"name": n, "file": f} for n, f in zip(ds.names, files)],
               "rejected": [], "skipped_entries": ds.skipped, "max_side": max_side}
    (out / "ingest.json").write_text(json.dumps(summary, indent=1))
    log(f"{ds.format} dataset: {len(ds)} posed images ({', '.join(sorted(set(ds.split) - {''})) or 'no split'})")
    return {"kind": "posed", "format": ds.format, "accepted": len(ds), "skipped": len(ds.skipped)}
