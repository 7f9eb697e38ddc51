"""The common result of every dataset loader, `PosedDataset`, and helpers the loaders share.

Conventions (every loader converts to these and nothing downstream converts again):

- cameras: `rtrf.cameras.Cameras`, camera-to-world 4x4 with OpenCV camera axes (x right, y down,
  z forward), intrinsics in pixels of the image files as stored (pixel centres at integer + 0.5,
  which is also COLMAP's and NeRF's convention for cx = W/2), one entry per frame.
- names: unique frame names. A frame's name is its image file stem ("r_26", "0001") whenever the
  stems are unique in the dataset; when two files share a stem (Blender: train/r_0, val/r_0,
  test/r_0) every name is the image path without the extension relative to the deepest folder
  holding all the images, with "/" separators ("train/r_26"), so a dataset and its exports get
  the same names. The source file stem is always `name.rsplit("/", 1)[-1]`
  (see `PosedDataset.stems`).
- image sizes come from the image files' headers (PIL reads only the header), never from a
  hard-coded resolution; where the format states a size and the file differs by a uniform scale
  (a downscaled copy), the intrinsics are scaled to the file and a note says so.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError
from rtrf.cameras import Cameras

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".JPG", ".JPEG", ".PNG", ".exr", ".EXR", ".tif", ".tiff", ".bmp")
SPLITS = ("train", "val", "test", "")


def observations_in(observations: np.ndarray, keep: list[int]) -> np.ndarray:
    """The rows of `observations` ((K, 2) int: frame index, point row) whose frame is in `keep`
    (frame indices), each frame renumbered to its position in `keep`."""
    size = max(max(keep, default=-1), int(observations[:, 0].max(initial=-1))) + 1
    position = np.full(size, -1)
    position[keep] = np.arange(len(keep))
    k = position[observations[:, 0]]
    return np.column_stack([k, observations[:, 1]])[k >= 0]


@dataclass
class PosedDataset:
    """Images with known cameras, in the project's one convention (see the module docstring).

    format: "blender", "dnerf", "nerfstudio", "colmap", "llff" or "nsvf".
    names: unique frame names (file stems, or split-prefixed stems when stems collide).
    files: absolute image paths.
    cameras: OpenCV c2w, pixels, one per frame.
    split: per frame "train" | "val" | "test" | "" (the format defines no split).
    times: (N,) in [-1, 1] for dynamic datasets (D-NeRF time t in [0, 1] -> 2t - 1), else None.
    background: "white" where images carry alpha to composite over white (NeRF's white_bkgd) or are
        masked to white (NSVF), else "none" (opaque photos).
    aabb: (2, 3) scene box [min, max] in the dataset's world frame where the format defines one.
    near_far: (near, far) where the format defines it.
    distortion: {"model": ..., coefficient name: value, ...} where the format gives non-zero lens
        distortion (recorded only: no loader undistorts), else None.
    skipped: one human-readable line per entry that was left out and why.
    trajectory: a render path the dataset ships (NSVF test_traj.txt), else None.
    points: (P, 3) float64 sparse points in the world frame where the format has them (COLMAP), else None.
    observations: with points, (K, 2) int64 rows (frame index, row of `points`): which frame saw which point.
    notes: other human-readable remarks from the loader (choices made, conversions applied).
    source: the path the dataset was loaded from.
    """

    format: str
    names: list[str]
    files: list[Path]
    cameras: Cameras
    split: list[str]
    times: np.ndarray | None = None
    background: str = "none"
    aabb: np.ndarray | None = None
    near_far: tuple[float, float] | None = None
    distortion: dict | None = None
    skipped: list[str] = field(default_factory=list)
    trajectory: Cameras | None = None
    points: np.ndarray | None = None
    observations: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    source: Path | None = None

    def __post_init__(self) -> None:
        n = len(self.cameras)
        self.files = [Path(f) for f in self.files]
        for key in ("names", "files", "split"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"PosedDataset: {key} has {len(getattr(self, key))} entries for {n} cameras")
        if len(set(self.names)) != n:
            raise ValueError("PosedDataset: frame names are not unique")
        bad = sorted({s for s in self.split if s not in SPLITS})
        if bad:
            raise ValueError(f"PosedDataset: unknown split labels {bad}")
        if self.times is not None:
            self.times = np.asarray(self.times, np.float64).reshape(n)
        if self.aabb is not None:
            self.aabb = np.asarray(self.aabb, np.float64).reshape(2, 3)
        if self.near_far is not None:
            self.near_far = (float(self.near_far[0]), float(self.near_far[1]))
        if (self.points is None) != (self.observations is None):
            raise ValueError("PosedDataset: points and observations come together")
        if self.points is not None:
            self.points = np.asarray(self.points, np.float64).reshape(-1, 3)
            self.observations = np.asarray(self.observations, np.int64).reshape(-1, 2)
            frames, rows = self.observations.T
            if len(frames) and not (
                frames.min() >= 0 and frames.max() < n and rows.min() >= 0 and rows.max() < len(self.points)
            ):
                raise ValueError("PosedDataset: an observation names a frame or point that is not there")

    def __len__(self) -> int:
        return len(self.cameras)

    def subset(self, keep: list[int]) -> PosedDataset:
        """The dataset of frames `keep` (indices, increasing), their observations renumbered."""
        observations = None if self.observations is None else observations_in(self.observations, keep)
        return replace(
            self,
            names=[self.names[i] for i in keep],
            files=[self.files[i] for i in keep],
            cameras=self.cameras.subset(keep),
            split=[self.split[i] for i in keep],
            times=None if self.times is None else self.times[keep],
            observations=observations,
        )

    @property
    def stems(self) -> list[str]:
        """The image file stem of each frame (what evaluation names its renders after)."""
        return [Path(f).stem for f in self.files]

    def indices(self, split: str) -> np.ndarray:
        """Frame indices whose split label is `split`."""
        return np.array([i for i, s in enumerate(self.split) if s == split], dtype=np.int64)


# -- validation ------------------------------------------------------------------------------


def check_rigid(matrix, where: str, frame: str, tol: float = 1e-4) -> np.ndarray:
    """Return `matrix` as a float64 4x4 after checking it is a rigid transform.

    Rotation block: R^T R = I within `tol` and det(R) = +1 within `tol`; bottom row (if given)
    0 0 0 1. A 3x4 matrix gets the bottom row appended. Raises a PipelineError naming the file
    (`where`) and the frame. The accepted rotation is snapped to the nearest exact rotation (SVD),
    so float32-rounded matrices (NeRF json files) become exactly orthonormal; the change is below
    `tol` and makes exports (quaternions) round-trip exactly.
    """
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise PipelineError(
            f"{where}: the matrix of frame {frame} is not numeric", "give a 4x4 camera-to-world matrix of numbers"
        ) from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise PipelineError(
            f"{where}: the matrix of frame {frame} has shape {m.shape}, expected 4x4",
            "give a 4x4 camera-to-world matrix (rows of 4 numbers)",
        )
    if not np.all(np.isfinite(m)):
        raise PipelineError(f"{where}: the matrix of frame {frame} has non-finite values", "fix or remove that frame")
    r = m[:3, :3]
    ortho = np.abs(r.T @ r - np.eye(3)).max()
    det = np.linalg.det(r)
    if ortho > tol or abs(det - 1.0) > tol:
        raise PipelineError(
            f"{where}: the pose of frame {frame} is not a rigid transform "
            f"(max |R^T R - I| = {ortho:.3g}, det R = {det:.6g}; expected 0 and +1 within {tol:g})",
            "the rotation block must be orthonormal with determinant +1: remove scale or shear "
            "from that matrix, or check the file is camera-to-world and not a projection matrix",
        )
    if np.abs(m[3] - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        raise PipelineError(
            f"{where}: the matrix of frame {frame} has bottom row {m[3].tolist()}, expected [0, 0, 0, 1]",
            "give an affine camera-to-world matrix",
        )
    m[3] = [0.0, 0.0, 0.0, 1.0]
    u, _, vt = np.linalg.svd(r)  # snap to the nearest rotation (changes at most ~tol)
    m[:3, :3] = u @ vt
    return m


def require(mapping: dict, key: str, where: str, context: str = ""):
    """mapping[key], or a PipelineError naming the key, the file and (optionally) the frame."""
    if not isinstance(mapping, dict) or key not in mapping:
        ctx = f" in {context}" if context else ""
        raise PipelineError(
            f"{where}: missing key '{key}'{ctx}", f"add '{key}' to the file (see the format's documentation)"
        )
    return mapping[key]


def number(value, key: str, where, context: str = "") -> float:
    """`value` (a format file's entry `key`) as a finite float, or a PipelineError naming the key,
    the file and (optionally) the frame."""
    ctx = f" in {context}" if context else ""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise PipelineError(
            f"{where}: '{key}'{ctx} is {value!r}, not a number", f"write '{key}' as a plain number"
        ) from None
    if not math.isfinite(x):
        raise PipelineError(f"{where}: '{key}'{ctx} is {x}", f"give '{key}' a finite value")
    return x


def field_of_view(value, key: str, where, context: str = "") -> float:
    """An angle of view in radians, strictly between 0 and pi (a focal length must be finite and positive)."""
    angle = number(value, key, where, context)
    if not 0.0 < angle < math.pi:
        ctx = f" in {context}" if context else ""
        raise PipelineError(
            f"{where}: '{key}'{ctx} is {angle}, not an angle of view in (0, pi) radians",
            f"give '{key}' in radians (a 50 mm lens on 36 mm film: 0.691)",
        )
    return angle


def check_cameras(ds: PosedDataset) -> None:
    """Every frame's focal lengths finite and positive and its principal point finite, else a
    PipelineError naming the dataset and the frame (a loader's conversion may hide the key)."""
    c = ds.cameras
    for i, name in enumerate(ds.names):
        fx, fy, cx, cy = (float(v[i]) for v in (c.fx, c.fy, c.cx, c.cy))
        if not (0.0 < fx < math.inf and 0.0 < fy < math.inf and math.isfinite(cx) and math.isfinite(cy)):
            raise PipelineError(
                f"{ds.source}: frame {name} has focal lengths fx={fx:g}, fy={fy:g} and principal point "
                f"cx={cx:g}, cy={cy:g}; focal lengths must be positive and all four finite",
                "fix the intrinsics of that frame (focal lengths in pixels, e.g. fl_x / fl_y)",
            )


def read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise PipelineError(f"{path}: not valid JSON ({e})", "fix the file's syntax") from None
    except OSError as e:
        raise PipelineError(f"{path}: cannot be read ({e.strerror})", "check the path and permissions") from None
    if not isinstance(data, dict):
        raise PipelineError(f"{path}: expected a JSON object at the top level", "check the file is a transforms file")
    return data


def read_numbers(path: Path) -> list[list[float]]:
    """Non-empty, non-comment lines of a whitespace-separated text file as lists of floats."""
    rows = []
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise PipelineError(f"{path}: cannot be read ({e.strerror})", "check the path and permissions") from None
    for k, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            rows.append([float(w) for w in line.replace(",", " ").split()])
        except ValueError:
            raise PipelineError(
                f"{path}: line {k} is not a row of numbers: {line[:60]!r}",
                "the file must hold whitespace-separated numbers",
            ) from None
    return rows


# -- images ----------------------------------------------------------------------------------


def image_info(path: Path) -> tuple[int, int, bool, int]:
    """(width, height, has_alpha, exif_orientation) from the file header, without decoding pixels."""
    from pipeline.image_files import open_image

    try:
        with open_image(path) as im:
            w, h = im.size
            alpha = im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info)
            orient = 1
            try:  # JPEG/TIFF parse EXIF with the header; for PNG getexif() would read the whole file
                if im.format in ("JPEG", "MPO", "TIFF"):
                    orient = int(im.getexif().get(0x0112, 1))
            except Exception:  # noqa: BLE001 - a broken EXIF block only loses the orientation note
                pass
            return int(w), int(h), bool(alpha), orient
    except FileNotFoundError:
        raise PipelineError(f"{path}: image file missing", "restore the file or remove its entry") from None
    except OSError as e:
        raise PipelineError(
            f"{path}: cannot read the image header ({e})",
            "the file is not an image PIL can read; convert it to PNG or JPEG",
        ) from None


def resolve_image(base: Path, file_path: str, default_ext: str | None = None) -> Path | None:
    """The image a format's `file_path` refers to, or None when no such file exists.

    Tries the path as written, then (if it has no image extension) with `default_ext` and then the
    usual image extensions appended.
    """
    p = Path(file_path)
    p = p if p.is_absolute() else base / p
    candidates = []
    if default_ext:
        candidates.append(p.with_name(p.name + default_ext))
    candidates.append(p)
    if p.suffix not in IMAGE_EXTENSIONS:
        candidates += [p.with_name(p.name + ext) for ext in IMAGE_EXTENSIONS]
    for c in candidates:
        if c.is_file():
            return Path(os.path.abspath(c))
    return None


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside `folder`, sorted by name."""
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix in IMAGE_EXTENSIONS and not p.name.startswith(".")),
        key=lambda p: p.name,
    )


def frame_names(files: list[Path], root: Path | None = None) -> list[str]:
    """Unique frame names: the file stems, or, when stems collide, each file's path without extension
    relative to the deepest folder holding all the files ("train/r_0"), "/"-separated.

    (`root` is accepted for call-site clarity and ignored: the common folder makes the names the
    same whichever file refers to the images, e.g. a Blender dataset and its nerfstudio export.)
    """
    stems = [Path(f).stem for f in files]
    if len(set(stems)) == len(stems):
        return stems
    common = Path(os.path.commonpath([str(Path(f).resolve().parent) for f in files]))
    names = [Path(f).resolve().with_suffix("").relative_to(common).as_posix() for f in files]
    if len(set(names)) != len(names):  # same path with two extensions: keep the extension
        names = [n + Path(f).suffix for n, f in zip(names, files)]
    return names


def fit_intrinsics(fx, fy, cx, cy, ref_w, ref_h, img_w, img_h, where: str, notes: list[str] | None = None):
    """Intrinsics given for a ref_w x ref_h image, adapted to the stored img_w x img_h file.

    Equal sizes: unchanged. A uniform rescale (both axes agree to within rounding to whole pixels):
    scaled, with a note. Anything else: PipelineError naming the file.
    """
    if int(ref_w) == img_w and int(ref_h) == img_h:
        return fx, fy, cx, cy
    sx, sy = img_w / float(ref_w), img_h / float(ref_h)
    if abs(round(ref_w * sy) - img_w) <= 1 and abs(round(ref_h * sx) - img_h) <= 1:
        if notes is not None:
            notes.append(
                f"{where}: image is {img_w}x{img_h} but the intrinsics are for "
                f"{int(ref_w)}x{int(ref_h)}; intrinsics scaled by {sx:.6g} x {sy:.6g}"
            )
        return fx * sx, fy * sy, cx * sx, cy * sy
    raise PipelineError(
        f"{where}: image is {img_w}x{img_h} but the dataset's intrinsics are for {int(ref_w)}x{int(ref_h)} "
        "(not a uniform rescale)",
        "use the original images, or give intrinsics for the images as stored",
    )


def exif_note(files_orient: list[tuple[Path, int]]) -> list[str]:
    rotated = [f for f, o in files_orient if o not in (0, 1)]
    if not rotated:
        return []
    return [
        f"{len(rotated)} image(s) carry an EXIF rotation (e.g. {rotated[0]}); the cameras refer to the "
        "stored pixel grid, so read these images without applying the EXIF orientation"
    ]


@dataclass
class FrameList:
    """What a loader gathers, one entry per frame it keeps: the image file, its (4, 4) OpenCV
    camera-to-world, its pinhole intrinsics (fx, fy, cx, cy) and size (width, height) in pixels of
    the image as stored, its split label and its EXIF orientation tag."""

    files: list[Path] = field(default_factory=list)
    c2ws: list[np.ndarray] = field(default_factory=list)
    intrinsics: list[tuple[float, float, float, float]] = field(default_factory=list)
    sizes: list[tuple[int, int]] = field(default_factory=list)
    split: list[str] = field(default_factory=list)
    orientations: list[int] = field(default_factory=list)

    def add(
        self, file: Path, c2w: np.ndarray, intrinsics, size: tuple[int, int], orientation: int, split: str = ""
    ) -> None:
        """One kept frame; intrinsics: (fx, fy, cx, cy), size: (width, height), pixels."""
        self.files.append(file)
        self.c2ws.append(c2w)
        self.intrinsics.append(tuple(intrinsics))
        self.sizes.append(size)
        self.split.append(split)
        self.orientations.append(orientation)

    def __len__(self) -> int:
        return len(self.files)

    def cameras(self) -> Cameras:
        k, wh = np.array(self.intrinsics, np.float64), np.array(self.sizes)
        return Cameras(np.array(self.c2ws), k[:, 0], k[:, 1], k[:, 2], k[:, 3], wh[:, 0], wh[:, 1])

    def dataset(self, format: str, root: Path, notes: list[str], **fields) -> PosedDataset:
        """The PosedDataset of these frames, named relative to `root` (frame_names), the EXIF note
        after `notes`; `fields`: its other fields (times, background, aabb, ...)."""
        return PosedDataset(
            format=format,
            names=frame_names(self.files, root),
            files=self.files,
            cameras=self.cameras(),
            split=self.split,
            notes=notes + exif_note(list(zip(self.files, self.orientations))),
            **fields,
        )
