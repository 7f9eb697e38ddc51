"""The files one stage writes and another reads, one dataclass each with `load` and `save`.

Each class names its file (`FILE`); `load(path)` and `save(path)` take that file's path or the
stage's entry folder that holds it. The JSON on disk is what the stages have always written (same
keys, same order, same indentation), so cache entries written before these classes stay valid:
`OPTIONAL` fields are left out of the file when they are None (a key only some inputs have).
Nested records (one per image, per attempt, per held-out view) stay JSON objects.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import ClassVar

from rtrf.cameras import Cameras, load_cameras_json, save_cameras_json

from .errors import PipelineError

CAMERAS_CONVENTION = "c2w 4x4, OpenCV"
"""How the `convention` of every camera file `rtrf.cameras.save_cameras_json` writes begins."""


def _path(path: Path, name: str) -> Path:
    path = Path(path)
    return path / name if path.is_dir() else path


class Handoff:
    """Base of the JSON handoffs: fields in file order, `OPTIONAL` ones left out when None."""

    FILE: ClassVar[str]
    OPTIONAL: ClassVar[tuple[str, ...]] = ()
    NUMPY: ClassVar[bool] = False  # the writer passes numpy scalars (written as floats)

    def to_json(self) -> dict:
        return {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if not (f.name in self.OPTIONAL and getattr(self, f.name) is None)
        }

    @classmethod
    def from_json(cls, data: dict):
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})

    def save(self, path: Path) -> Path:
        path = _path(path, self.FILE)
        path.write_text(json.dumps(self.to_json(), indent=1, default=float if self.NUMPY else None))
        return path

    @classmethod
    def load(cls, path: Path):
        return cls.from_json(json.loads(_path(path, cls.FILE).read_text()))


@dataclass
class Ingest(Handoff):
    """ingest.json: the accepted images (records with name and file, relative to the entry; photos
    and video frames also give source, width, height, original_size, exif_orientation, downscaled;
    video frames frame_index, time_s, sharpness), the rejected files with their reasons, and the
    longest side (pixels) images were downscaled to. kind: photos | video | posed."""

    FILE: ClassVar[str] = "ingest.json"
    OPTIONAL: ClassVar[tuple[str, ...]] = ("format", "skipped_non_images", "skipped_entries", "video")

    kind: str
    images: list[dict]
    rejected: list[dict]
    max_side: int
    format: str | None = None  # posed: the dataset format
    skipped_non_images: list[str] | None = None  # photos and video: files that are not images
    skipped_entries: list[str] | None = None  # posed: entries the loader skipped
    video: dict | None = None  # video: what was read and kept

    def to_json(self) -> dict:  # the order the three ingests have always written
        order = ["kind", "format", "images", "rejected", "skipped_non_images", "skipped_entries", "max_side", "video"]
        data = super().to_json()
        return {k: data[k] for k in order if k in data}


@dataclass
class CamerasFile:
    """cameras.json (posed cameras of ingest or poses) and trajectory.json (a dataset's render
    path), in the format of `rtrf.cameras.save_cameras_json`: names, cameras (c2w 4x4, OpenCV
    axes), files (relative to the entry) and what the input says about them."""

    FILE: ClassVar[str] = "cameras.json"

    names: list[str]
    cameras: Cameras
    files: list[str] | None = None
    format: str | None = None
    split: list[str] | None = None  # train | val | test | "" per camera
    background: str | None = None  # white | black | none
    aabb: list | None = None  # (2, 3) box of the dataset's own frame, or None
    near_far: list | None = None
    times: list[float] | None = None
    stems: list[str] | None = None
    skipped: list[str] | None = None
    notes: list[str] | None = None
    source: str | None = None  # trajectory.json: where the path comes from
    posed: bool = True  # a posed dataset's file: its keys are all written

    def _extra(self) -> dict:
        if self.posed:  # ingest of a posed dataset writes every key, None included
            keys = ["format", "split", "background", "aabb", "near_far", "times", "stems", "skipped", "notes"]
            return {k: getattr(self, k) for k in keys}
        keys = ["format", "background", "split", "source"]  # structure from motion's file, a render path
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}

    def save(self, path: Path) -> Path:
        path = _path(path, self.FILE)
        save_cameras_json(path, self.names, self.cameras, self.files, self._extra())
        return path

    @classmethod
    def recognises(cls, path: Path) -> bool:
        """True for a camera file this project wrote, whatever its name (its `convention` says so)."""
        path = Path(path)
        if not (path.is_file() and path.suffix == ".json"):
            return False
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise PipelineError(f"{path}: not readable JSON ({e})", "pass a cameras.json or transforms.json") from None
        return isinstance(data, dict) and str(data.get("convention", "")).startswith(CAMERAS_CONVENTION)

    @classmethod
    def load(cls, path: Path) -> CamerasFile:
        names, cams, data = load_cameras_json(_path(path, cls.FILE))
        frames = data["frames"]
        files = [f["file"] for f in frames] if all("file" in f for f in frames) else None
        meta = {f.name: data.get(f.name) for f in fields(cls) if f.name not in ("names", "cameras", "files", "posed")}
        return cls(names, cams, files, posed="aabb" in data, **meta)


@dataclass
class Poses(Handoff):
    """poses.json: what structure from motion registered and how (pipeline.sfm.SfmResult)."""

    FILE: ClassVar[str] = "poses.json"
    NUMPY: ClassVar[bool] = True

    registered: int
    total: int
    rung: str
    unregistered: dict[str, str]  # frame name -> why it was not registered
    mean_reprojection_error_px: float
    attempts: list[dict]
    warnings: list[str]
    options: dict  # pipeline.sfm.PosesConfig as run, and its seed
    points: int


@dataclass
class Scene(Handoff):
    """scene.json: the normalised scene. cameras: one `Cameras.to_dicts` record per view (world =
    the normalised frame); aabb (2, 3) the box; normalized_from_capture (4, 4) the similarity from
    the input's frame; files relative to the image stage's entry; times (one per view, the fields'
    time in [-1, 1]: a capture time t in [0, 1] is 2 t - 1) or None."""

    FILE: ClassVar[str] = "scene.json"

    names: list[str]
    files: list[str]
    stems: list[str]
    split: list[str]
    background: str
    format: str
    times: list[float] | None
    aabb: list[list[float]]
    normalized_from_capture: list[list[float]]
    up: list[float]
    cameras: list[dict]
    notes: list[str]

    def camera_set(self) -> Cameras:
        return Cameras.from_dicts(self.cameras)


@dataclass
class Views(Handoff):
    """views.json: the training views and the held-out ones, by name and by index into the scene."""

    FILE: ClassVar[str] = "views.json"

    train: list[str]
    heldout: list[str]
    train_index: list[int]
    heldout_index: list[int]
    strategy: str
    heldout_source: str
    notes: list[str] = field(default_factory=list)


@dataclass
class TrainSummary(Handoff):
    """train.json: how training went. stopped_by: "steps" or "time"; *_psnr in dB (None when not
    measured); image_size [W, H] of the training views; parameters at the start of training;
    kept: what this scene's model keeps that another's would leave out, and why: the space outside
        the box (contracted), a dynamic field's time (None when nothing)."""

    FILE: ClassVar[str] = "train.json"
    OPTIONAL: ClassVar[tuple[str, ...]] = ("kept",)

    steps: int
    train_seconds: float
    stopped_by: str
    step_limit: int
    time_budget_s: float
    stage_seconds_this_run: float
    parameters: int
    final_train_psnr: float | None
    final_heldout_psnr: float | None
    rays_per_s: float | None
    samples_per_ray: float | None
    skipped_steps: int
    background: str
    training_background: str
    device: str
    resolution: list[int]
    left_out: list[str]
    image_size: list[int]
    kept: list[str] | None = None

    def limit_text(self) -> str:
        """The limit that ended training: "5000-step limit" or "1080 s budget, at step 1900 of 5000"."""
        if self.stopped_by == "steps":
            return f"{self.step_limit}-step limit"
        return f"{self.time_budget_s:.0f} s budget" + (
            f", at step {self.steps} of {self.step_limit}" if self.step_limit else ""
        )


@dataclass
class Metrics(Handoff):
    """metrics.json: PSNR (dB) and SSIM per held-out view and their mean; image_size [W, H] or None."""

    FILE: ClassVar[str] = "metrics.json"

    mean: dict  # psnr, ssim, lpips (None where not measured)
    lpips: str
    n_views: int
    every: int
    image_size: list[int] | None
    background: str
    heldout_source: str
    views: list[dict]  # name, file (the render), psnr, ssim


@dataclass
class MeshSummary(Handoff):
    """mesh.json: the library's statistics of the extracted mesh (`rtrf.mesh.MeshResult.stats`,
    its run time left out; readable as attributes: vertices, faces, watertight, level, ...) and what
    the stage adds or replaces: frame (capture | normalized), colors (vertices coloured from photos
    and from the field), refined (the photo refinement, or None), heldout_check, and volume and
    bounds of the written mesh (normalised frame; they replace the library's, in its place); time:
    the capture time in [0, 1] a dynamic model's mesh shows (absent for a static model)."""

    FILE: ClassVar[str] = "mesh.json"
    NUMPY: ClassVar[bool] = True
    STAGE_KEYS: ClassVar[tuple[str, ...]] = ("frame", "colors", "refined", "heldout_check", "volume", "bounds")

    stats: dict
    frame: str
    colors: dict
    refined: dict | None
    heldout_check: dict | None
    volume: float
    bounds: list
    time: float | None = None

    def to_json(self) -> dict:  # the library's keys in its order, the stage's over them or after them
        data = dict(self.stats, **{k: getattr(self, k) for k in self.STAGE_KEYS})
        return data if self.time is None else dict(data, time=self.time)

    @classmethod
    def from_json(cls, data: dict) -> MeshSummary:
        added = (
            "frame",
            "colors",
            "refined",
            "heldout_check",
            "time",
        )  # the library's stats have volume and bounds too
        return cls(
            {k: v for k, v in data.items() if k not in added},
            **{k: data[k] for k in cls.STAGE_KEYS},
            time=data.get("time"),
        )

    def __getattr__(self, name: str):
        stats = self.__dict__.get("stats")
        if stats is not None and name in stats:
            return stats[name]
        raise AttributeError(f"mesh.json has no {name!r}")


@dataclass
class VideoSummary(Handoff):
    """video.json: per camera path its frames, size and the cameras moved out of the box; path and
    moved_cameras repeat the turntable's (where it was rendered); videos: file -> probe."""

    FILE: ClassVar[str] = "video.json"
    NUMPY: ClassVar[bool] = True
    OPTIONAL: ClassVar[tuple[str, ...]] = ("path", "moved_cameras")

    paths: dict
    path: dict | None = None
    moved_cameras: int | None = None
    videos: dict = field(default_factory=dict)
