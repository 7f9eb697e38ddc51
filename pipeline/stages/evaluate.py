"""evaluate: render every (K-th) held-out view, PSNR and SSIM per view and their mean."""
from __future__ import annotations

import json
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from tqdm import tqdm

from rtrf.metrics import image_metrics, mean_metrics

from ..cache import TIMINGS
from .common import load_trained, load_views, pick_device, read_json
from .frame import load_scene

LPIPS_NOTE = "unavailable: LPIPS needs pretrained backbone weights, which are not on this machine and are never downloaded"


def run_evaluate(train_entry: Path, frame_entry: Path, views_entry: Path, image_entry: Path, out: Path,
                 params: dict, log) -> dict:
    device = pick_device(params["device"])
    scene, cams = load_scene(frame_entry)
    views = read_json(views_entry / "views.json")
    model, _ = load_trained(train_entry, device)
    index = views["heldout_index"][:: params["every"]]
    sub, images = load_views(scene, cams, image_entry, index, params["max_side"], model.background_kind)
    renders = out / "renders"
    renders.mkdir()
    per_view, render_seconds = [], []
    for k, i in enumerate(tqdm(index, desc="evaluate", unit="view", dynamic_ncols=True)):
        t1 = time.time()
        rgb = model.render_camera(sub, k)["rgb"]
        m = image_metrics(rgb, images[k])
        stem = scene["stems"][i]
        if params["save_renders"]:
            iio.imwrite(renders / f"{stem}.png", (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8))
        per_view.append({"name": scene["names"][i], "file": f"renders/{stem}.png", **m})
        render_seconds.append(round(time.time() - t1, 3))
    mean = mean_metrics([{k: v for k, v in p.items() if k in ("psnr", "ssim")} for p in per_view])
    metrics = {"mean": {"psnr": mean.get("psnr"), "ssim": mean.get("ssim"), "lpips": None},
               "lpips": LPIPS_NOTE, "n_views": len(per_view), "every": params["every"],
               "image_size": [int(sub.width[0]), int(sub.height[0])] if len(index) else None,
               "background": model.background_kind, "heldout_source": views["heldout_source"],
               "views": per_view}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    per_view_s = float(np.mean(render_seconds)) if render_seconds else 0.0
    (out / TIMINGS).write_text(json.dumps({"render_seconds": render_seconds, "seconds_per_view": per_view_s}))
    log(f"{len(per_view)} held-out views: PSNR {mean.get('psnr', float('nan')):.2f} dB, "
        f"SSIM {mean.get('ssim', float('nan')):.3f} ({per_view_s:.1f} s per view)")
    return {"psnr": mean.get("psnr"), "ssim": mean.get("ssim"), "n_views": len(per_view)}
