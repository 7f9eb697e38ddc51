"""views: choose the N training views; every other posed view (or the test split) is held out."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from rtrf.cameras import Cameras

from ..config import ViewsConfig
from ..errors import PipelineError
from ..handoffs import Scene, Views
from .spec import Plan, StageSpec, image_entry

BLUR_FRACTION = 0.25
"""Candidates whose Laplacian variance is below this fraction of the median are avoided."""


def sharpness(path: Path, max_side: int = 320) -> float:
    """Variance of the Laplacian of the grey image, downscaled to `max_side`."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return 0.0
    s = max_side / max(img.shape)
    if s < 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(img, cv2.CV_64F).var())


def farthest_point(features: np.ndarray, count: int) -> list[int]:
    """Greedy farthest-point sampling; starts from the point nearest the features' mean."""
    chosen = [int(np.argmin(np.linalg.norm(features - features.mean(0), axis=1)))]
    dist = np.linalg.norm(features - features[chosen[0]], axis=1)
    while len(chosen) < count:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(features - features[nxt], axis=1))
    return chosen


def sequence_positions(m: int, count: int) -> list[int]:
    """`count` positions evenly spaced through 0..m-1, the first and the last included: position k
    is k (m - 1) / (count - 1) rounded half up, in integers (the D-NeRF sparse protocol takes 25)."""
    return [(2 * k * (m - 1) + (count - 1)) // (2 * (count - 1)) for k in range(count)]


def choose(
    cameras: Cameras,
    candidates: list[int],
    count: int,
    strategy: str,
    indices: list[int],
    seed: int,
    times: list[float] | None = None,
) -> list[int]:
    """Training views among `candidates` (positions into the camera list); `times` (one per
    camera, or None) orders the candidates of the "sequence" strategy (else their file order)."""
    if strategy == "sequence":
        ordered = sorted(candidates, key=lambda i: (times[i], i)) if times is not None else list(candidates)
        return [ordered[k] for k in sequence_positions(len(ordered), count)]
    if strategy == "indices":
        bad = [i for i in indices if not 0 <= i < len(candidates)]
        if bad:
            raise PipelineError(
                f"--view-indices {bad} out of range: there are {len(candidates)} candidate views (0..{len(candidates) - 1})",
                "give indices into the training candidates",
            )
        if len(set(indices)) != len(indices):
            raise PipelineError("--view-indices lists a view twice", "give each index once")
        return [candidates[i] for i in indices]
    if strategy == "even":
        picks = np.linspace(0, len(candidates), count, endpoint=False).astype(int)
        return [candidates[i] for i in picks]
    if strategy == "random":
        rng = np.random.default_rng(seed)
        return [candidates[i] for i in sorted(rng.choice(len(candidates), count, replace=False))]
    centers = cameras.centers[candidates]
    radius = np.linalg.norm(centers - centers.mean(0), axis=1).mean() or 1.0
    feats = np.concatenate([(centers - centers.mean(0)) / radius, cameras.forward[candidates]], 1)
    return [candidates[i] for i in sorted(farthest_point(feats, count))]


@dataclass
class ViewsStageConfig:
    """`pipeline.config.Config.views` and the run's seed (the random strategy draws with it)."""

    views: ViewsConfig
    seed: int

    @classmethod
    def of(cls, plan: Plan) -> ViewsStageConfig:
        return cls(plan.config.views, plan.config.seed)

    def key(self) -> dict:
        return dict(asdict(self.views), seed=self.seed)


def run_views(frame_entry: Path, images: Path, out: Path, cfg: ViewsStageConfig, log) -> dict:
    scene = Scene.load(frame_entry)
    cams = scene.camera_set()
    names, split = scene.names, scene.split
    strategy, indices = cfg.views.strategy, cfg.views.indices
    n = len(names)
    has_split = any(s in ("train", "test") for s in split)
    if has_split:
        candidates = [i for i in range(n) if split[i] == "train"]
        heldout = [i for i in range(n) if split[i] == "test"] or [i for i in range(n) if split[i] == "val"]
        source = "the dataset's test split"
    else:
        candidates, heldout, source = list(range(n)), None, "every posed view not chosen for training"
    count = len(indices) if strategy == "indices" else cfg.views.count
    limit = len(candidates) if has_split else len(candidates) - 1
    if strategy == "indices" and not indices:
        raise PipelineError("view strategy 'indices' needs --view-indices", "e.g. --view-indices 26,86,2,55")
    if count < 2 or count > limit:
        raise PipelineError(
            f"--views {count}: the capture has {len(candidates)} posed candidate views, "
            f"so use 2..{limit}" + ("" if has_split else " (at least one must be held out)"),
            f"pass --views between 2 and {limit}",
        )
    notes = []
    pool = candidates
    if strategy in ("spread", "even", "random"):
        sharp = np.array([sharpness(images / scene.files[i]) for i in candidates])
        ok = sharp >= BLUR_FRACTION * np.median(sharp)
        if ok.sum() >= count and not ok.all():
            pool = [c for c, k in zip(candidates, ok) if k]
            blurred = [names[c] for c, k in zip(candidates, ok) if not k]
            notes.append(f"avoided {len(blurred)} blurred candidate(s): {', '.join(blurred[:8])}")
    train = choose(cams, pool, count, strategy, indices, cfg.seed, scene.times)
    if heldout is None:
        heldout = [i for i in range(n) if i not in set(train)]
    Views(
        train=[names[i] for i in train],
        heldout=[names[i] for i in heldout],
        train_index=train,
        heldout_index=heldout,
        strategy=strategy,
        heldout_source=source,
        notes=notes,
    ).save(out)
    plot_cameras(cams, train, heldout, np.asarray(scene.aabb), out / "cameras_top.png")
    for line in notes:
        log(line)
    log(f"{len(train)} training views ({strategy}), {len(heldout)} held out ({source})")
    return {"train": len(train), "heldout": len(heldout)}


def plot_cameras(cams: Cameras, train: list[int], heldout: list[int], aabb: np.ndarray, path: Path) -> None:
    """The cameras seen from above (+z down onto the x-y plane), training views marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
    c, f = cams.centers, cams.forward
    ax.add_patch(
        plt.Rectangle(aabb[0, :2], *(aabb[1, :2] - aabb[0, :2]), fill=False, ls="--", color="grey", label="scene box")
    )
    for idx, color, label in ((heldout, "tab:blue", "held out"), (train, "tab:red", "training")):
        if idx:
            ax.scatter(c[idx, 0], c[idx, 1], c=color, s=25, label=label, zorder=3)
            ax.quiver(c[idx, 0], c[idx, 1], f[idx, 0], f[idx, 1], color=color, angles="xy", width=0.004)
    ax.set_aspect("equal")
    ax.set_title("cameras from above")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


SPEC = StageSpec(
    "views",
    1,
    lambda plan: ["frame", plan.image_stage],
    ViewsStageConfig.of,
    lambda ctx, cfg: run_views(ctx.inputs["frame"], image_entry(ctx.inputs), ctx.out, cfg, ctx.log),
    outputs=(Views.FILE, "cameras_top.png"),
    libraries=lambda plan: ["opencv-contrib-python-headless"],
)
