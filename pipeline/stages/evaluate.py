"""evaluate: render every (K-th) held-out view, PSNR and SSIM per view and their mean.

A dynamic model renders each view at its own time (every test frame of a D-NeRF capture, each
at its time); its per-view records also carry that capture time in [0, 1] ("time")."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from tqdm import tqdm

from rtrf.metrics import image_metrics, mean_metrics

from ..cache import TIMINGS
from ..config import EvaluateConfig
from ..handoffs import Metrics, Views
from .common import load_trained, load_views, pick_device
from .frame import load_scene
from .spec import Plan, StageSpec, on_trained_model, trained_model_inputs

LPIPS_NOTE = (
    "unavailable: LPIPS needs pretrained backbone weights, which are not on this machine and are never downloaded"
)


@dataclass
class EvaluateStageConfig:
    """`pipeline.config.Config.evaluate`, the device and the resolution (the training one, longest side in pixels)."""

    evaluate: EvaluateConfig
    device: str
    max_side: int

    @classmethod
    def of(cls, plan: Plan) -> EvaluateStageConfig:
        return cls(plan.config.evaluate, plan.config.train.device, plan.config.train.max_side)

    def key(self) -> dict:
        return dict(asdict(self.evaluate), device=self.device, max_side=self.max_side)


def run_evaluate(
    train_entry: Path, frame_entry: Path, views_entry: Path, image_dir: Path, out: Path, cfg: EvaluateStageConfig, log
) -> dict:
    device = pick_device(cfg.device)
    every = cfg.evaluate.every
    scene, cams = load_scene(frame_entry)
    views = Views.load(views_entry)
    model, _ = load_trained(train_entry, device)
    index = views.heldout_index[::every]
    sub, images = load_views(scene, cams, image_dir, index, cfg.max_side, model.background_kind)
    renders = out / "renders"
    renders.mkdir()
    per_view, render_seconds = [], []
    dynamic = model.field.dynamic
    for k, i in enumerate(tqdm(index, desc="evaluate", unit="view", dynamic_ncols=True)):
        t1 = time.time()
        at = float(scene.times[i]) if dynamic else None  # the field time of the view
        rgb = model.render_camera(sub, k, time=at)["rgb"]
        m = image_metrics(rgb, images[k])
        stem = scene.stems[i]
        if cfg.evaluate.save_renders:
            iio.imwrite(renders / f"{stem}.png", (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8))
        per_view.append(
            {
                "name": scene.names[i],
                "file": f"renders/{stem}.png",
                **m,
                **({"time": round((at + 1) / 2, 6)} if dynamic else {}),
            }
        )
        render_seconds.append(round(time.time() - t1, 3))
    mean = mean_metrics([{k: v for k, v in p.items() if k in ("psnr", "ssim")} for p in per_view])
    Metrics(
        mean={"psnr": mean.get("psnr"), "ssim": mean.get("ssim"), "lpips": None},
        lpips=LPIPS_NOTE,
        n_views=len(per_view),
        every=every,
        image_size=[int(sub.width[0]), int(sub.height[0])] if len(index) else None,
        background=model.background_kind,
        heldout_source=views.heldout_source,
        views=per_view,
    ).save(out)
    per_view_s = float(np.mean(render_seconds)) if render_seconds else 0.0
    (out / TIMINGS).write_text(json.dumps({"render_seconds": render_seconds, "seconds_per_view": per_view_s}))
    log(
        f"{len(per_view)} held-out views: PSNR {mean.get('psnr', float('nan')):.2f} dB, "
        f"SSIM {mean.get('ssim', float('nan')):.3f} ({per_view_s:.1f} s per view)"
    )
    return {"psnr": mean.get("psnr"), "ssim": mean.get("ssim"), "n_views": len(per_view)}


SPEC = StageSpec(
    "evaluate",
    1,
    trained_model_inputs,
    EvaluateStageConfig.of,
    on_trained_model(run_evaluate),
    outputs=(Metrics.FILE, "renders", TIMINGS),
    shown=(Metrics.FILE,),
    libraries=lambda plan: ["torch", "scikit-image"],
)
