"""`run_sfm`: the attempt ladder (package docstring), from the photos to the kept, checked model."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.errors import PipelineError

from .checks import check, consensus, model_stats, score
from .database import camera_groups, database_summary, extract, match
from .mapping import MIN_IMAGES, run_mapper
from .options import PosesConfig, SfmResult
from .relocalise import leave_one_out, relocalise
from .undistort import undistort

LADDER = (
    ("incremental", "default", "incremental"),
    ("sparse", "sparse", "sparse"),
    ("global", "sparse", "global"),
    ("global-default", "default", "global"),
)
"""(attempt name, feature set, mapper), in the order they run."""
MIN_INLIERS = {"default": 15, "sparse": 10}
"""Inlier matches for a pair to count as verified in the logs, per feature set: COLMAP's two-view
`min_num_inliers` default, and the sparse preset's (`database.match`)."""
_NO_MODEL = {
    "registered": 0,
    "n_points": 0,
    "mean_reprojection_error": math.inf,
    "mean_track_length": 0.0,
    "min_fraction_in_front": 0.0,
    "fraction_in_front": 0.0,
    "fraction_looking_at_centroid": 0.0,
}

_REASON_TEXT = {
    "no features": "no features: blank, blurred or without texture",
    "no matches": "matched no other photo",
    "not registered": "matched other photos but could not be placed with them",
}
"""What each `SfmResult.unregistered` reason means, as the messages spell it out."""


def _unregistered_reasons(
    names: list[str], registered: set[str], keypoints: dict[str, int], partners: dict[str, int]
) -> dict[str, str]:
    reasons = {}
    for n in names:
        if n in registered:
            continue
        if keypoints.get(n, 0) == 0:
            reasons[n] = "no features"
        elif partners.get(n, 0) == 0:
            reasons[n] = "no matches"
        else:
            reasons[n] = "not registered"
    return reasons


class _Run:
    """One call of `run_sfm`: its inputs, and what the attempts found so far."""

    def __init__(
        self,
        pycolmap,
        image_dir: Path,
        names: list[str],
        work_dir: Path,
        options: PosesConfig,
        log: Callable[[str], None],
        labels: dict[str, str],
        seed: int,
    ):
        self.pycolmap, self.image_dir, self.names, self.work_dir = pycolmap, image_dir, names, work_dir
        self.options, self.log, self.labels, self.seed = options, log, labels, seed
        self.camera_groups = camera_groups(image_dir, names)
        self.order = {n: k for k, n in enumerate(names)}
        self.needed = max(MIN_IMAGES, math.ceil(options.min_registered_fraction * len(names) - 1e-9))
        self.timings: dict[str, float] = {}
        self.attempts: list[dict] = []
        self.models: dict[str, object] = {}  # attempt name -> its chosen reconstruction
        self.groups: dict[str, list[list[str]]] = {}  # attempt name -> registered names of each model, best first
        self.summaries: dict[str, tuple] = {}  # feature set -> (keypoints, partners)
        self.warnings: list[str] = []

    def label(self, name: str) -> str:
        return self.labels.get(name, name)

    def label_all(self, group) -> str:
        return ", ".join(self.label(n) for n in group)

    def describe(self, reasons: dict[str, str]) -> str:
        """'a.jpg (why), b.jpg (why)' with every reason spelled out (_REASON_TEXT)."""
        return ", ".join(f"{self.label(n)} ({_REASON_TEXT.get(r, r)})" for n, r in reasons.items())

    def features(self, kind: str) -> Path:
        """The database of feature set `kind` ("default" or "sparse"), extracted and matched once."""
        db = self.work_dir / f"{kind}.db"
        if kind in self.summaries:
            return db
        for suffix in ("", "-wal", "-shm"):
            Path(str(db) + suffix).unlink(missing_ok=True)
        t0 = time.perf_counter()
        extract(
            self.pycolmap, db, self.image_dir, self.camera_groups, self.options, self.seed, sparse=(kind == "sparse")
        )
        self.timings[f"features_{kind}"] = time.perf_counter() - t0
        keypoints, _, _ = database_summary(self.pycolmap, db, 0)
        n_groups = len(self.camera_groups)
        self.log(
            f"sfm: {kind} features: {len(keypoints)} images, "
            f"median {int(np.median(list(keypoints.values()) or [0]))} keypoints "
            f"({'one shared camera' if n_groups == 1 else f'{n_groups} cameras, one per photo size and EXIF camera'}), "
            f"{self.timings[f'features_{kind}']:.1f} s"
        )
        t0 = time.perf_counter()
        tried = match(self.pycolmap, db, self.options, self.seed, sparse=(kind == "sparse"))
        self.timings[f"matches_{kind}"] = time.perf_counter() - t0
        keypoints, partners, n_pairs = database_summary(self.pycolmap, db, MIN_INLIERS[kind])
        self.summaries[kind] = (keypoints, partners)
        lonely = [n for n in self.names if partners.get(n, 0) == 0]
        self.log(
            f"sfm: {kind} {tried}: {n_pairs} verified pairs"
            + (f", no verified pair for {self.label_all(lonely)}" if lonely else "")
            + f", {self.timings[f'matches_{kind}']:.1f} s"
        )
        return db

    def attempt(self, rung: str, feature_set: str, mapper: str) -> bool:
        """Run one rung of the ladder; record it in `attempts` (and its best model in `models`).
        True when it passed its self-checks."""
        db = self.features(feature_set)
        t0 = time.perf_counter()
        record = {"name": rung, "n_images": len(self.names)}
        try:
            found = run_mapper(
                self.pycolmap, mapper, db, self.image_dir, self.work_dir / f"sparse_{rung}", self.names, self.seed
            )
            error = None
        except Exception as e:  # pycolmap raises on degenerate input; treat as a failed attempt
            found, error = {}, f"{type(e).__name__}: {e}"
        candidates = []
        for rec in found.values():
            stats = model_stats(rec)
            candidates.append((score(stats, check(stats, self.needed, self.options)), stats, rec))
        if candidates:
            candidates.sort(key=lambda c: c[0], reverse=True)
            _, stats, rec = candidates[0]
            why = check(stats, self.needed, self.options)
            self.models[rung] = rec
            self.groups[rung] = [
                sorted((r.image(i).name for i in r.reg_image_ids()), key=self.order.__getitem__)
                for _, _, r in candidates
            ]
        else:
            stats = dict(_NO_MODEL)
            why = [error or ("no model (no good initial image pair)" if mapper != "global" else "no model")]
        seconds = time.perf_counter() - t0
        self.timings[f"mapping_{rung}"] = seconds
        record.update(stats)
        record.update(n_models=len(found), passed=not why, why_not=why, seconds=seconds)
        self.attempts.append(record)
        self.log(
            f"sfm: attempt {rung}: {stats['registered']}/{len(self.names)} registered "
            f"({len(found)} model(s)), reprojection {stats['mean_reprojection_error']:.2f} px, "
            f"track length {stats['mean_track_length']:.2f}, "
            f"in front {100 * stats['min_fraction_in_front']:.0f}% (worst camera), "
            f"{'passed' if not why else 'failed: ' + '; '.join(why)}, {seconds:.1f} s"
        )
        return not why

    def record(self, rung: str) -> dict:
        return next(a for a in self.attempts if a["name"] == rung)

    def cross_check(self) -> str | None:
        """The attempt kept by `consensus` among those that passed, its doubted cameras
        re-localised (`relocalise`); None when none passed."""
        passed = {a["name"]: self.models[a["name"]] for a in self.attempts if a["passed"]}
        if not passed:
            return None
        # the default attempt failed (typically 2-3 images registered): it is no witness
        kept, found = consensus(passed, {k: v for k, v in self.models.items() if k != "incremental"}, self.attempts)
        self.warn(found)
        unconfirmed = self.record(kept)["unconfirmed"]
        self.log(
            f"sfm: kept attempt {kept} ("
            + (f"unconfirmed: {', '.join(unconfirmed)}" if unconfirmed else "every camera confirmed by another attempt")
            + ")"
        )
        if unconfirmed:
            self.relocalise_doubted(kept, unconfirmed)
        return kept

    def warn(self, found: list[str]) -> None:
        self.warnings.extend(found)
        for w in found:
            self.log("sfm: warning: " + w)

    def relocalise_doubted(self, kept: str, unconfirmed: list[str]) -> None:
        """Re-localise the kept model's unconfirmed cameras against its confirmed ones; those that
        fail are left out (named in the log, the warnings and `unregistered`). Where the confirmed
        cameras are too few to test them, each is checked in place instead (`check_in_place`)."""
        rec = self.models[kept]
        stems = set(unconfirmed)
        doubted = [rec.image(i).name for i in rec.reg_image_ids() if Path(rec.image(i).name).stem in stems]
        doubted.sort(key=self.order.__getitem__)
        db_path = self.work_dir / f"{next(f for r, f, _ in LADDER if r == kept)}.db"
        if 2 * len(doubted) > rec.num_reg_images():
            # The confirmed cameras are the minority: too narrow a reference to re-localise the rest
            # against (they often see another part of the scene).
            self.check_in_place(kept, db_path, doubted)
            return
        as_mapped = self.pycolmap.Reconstruction(rec)  # deep copy: relocalise works in place
        t0 = time.perf_counter()
        done = relocalise(self.pycolmap, rec, db_path, doubted, self.options.max_mean_reprojection_px, self.seed)
        self.timings["relocalise"] = time.perf_counter() - t0
        if rec.num_reg_images() < self.needed and done.untested == set(done.left_out):
            # Nothing refuted these cameras: they see too little of what the confirmed ones see to be
            # tested against them, and leaving them out would fail the run.
            self.models[kept] = as_mapped
            self.check_in_place(kept, db_path, sorted(done.left_out, key=self.order.__getitem__))
            return
        for name, how in done.kept.items():
            self.log(f"sfm: {self.label(name)}: no other attempt confirmed its pose; {how}")
        self.warn(
            [
                f"{self.label(name)} left out of training: no other attempt confirms its pose and it could "
                f"not be re-localised against the confirmed cameras: {why}"
                for name, why in done.left_out.items()
            ]
        )
        record = self.record(kept)
        record.update(relocalised=done.kept, left_out=done.left_out)
        record["registered_after_relocalisation"] = int(rec.num_reg_images())
        self.require_enough(kept, done.left_out, "re-localised")

    def check_in_place(self, kept: str, db_path: Path, names: list[str]) -> None:
        """Each camera of `names` checked where attempt `kept` placed it against the model's other
        cameras (`leave_one_out`): kept when it agrees, left out when its matches refute the pose,
        kept as mapped with a warning naming it when they are too few to tell."""
        rec = self.models[kept]
        t0 = time.perf_counter()
        verdicts = leave_one_out(self.pycolmap, rec, db_path, names, self.seed)
        self.timings["check_in_place"] = time.perf_counter() - t0
        ids = {rec.image(i).name: i for i in rec.reg_image_ids()}
        refuted = {n: v.why for n, v in verdicts.items() if not v.agrees and not v.untested}
        for name in refuted:
            rec.deregister_frame(rec.image(ids[name]).frame_id)
        for name, v in verdicts.items():
            if v.agrees:
                self.log(f"sfm: {self.label(name)}: no other attempt confirmed its pose; checked in place: {v.why}")
        self.warn(
            [
                f"{self.label(n)} is confirmed by no other attempt and could not be checked ({v.why}); kept as mapped"
                for n, v in verdicts.items()
                if v.untested
            ]
            + [
                f"{self.label(n)} left out of training: no other attempt confirms its pose, and {why}"
                for n, why in refuted.items()
            ]
        )
        record = self.record(kept)
        record.update(
            checked_in_place={n: v.why for n, v in verdicts.items() if v.agrees},
            unchecked={n: v.why for n, v in verdicts.items() if v.untested},
            left_out=refuted,
        )
        record["registered_after_relocalisation"] = int(rec.num_reg_images())
        self.require_enough(kept, refuted, "checked in place")

    def require_enough(self, kept: str, left_out: dict[str, str], how: str) -> None:
        """Fail when the cameras `left_out` of attempt `kept` leave fewer photos than needed."""
        rec = self.models[kept]
        if rec.num_reg_images() >= self.needed:
            return
        raise PipelineError(
            f"structure from motion failed: attempt {kept} was kept, but of its cameras that no other attempt "
            f"confirms {len(left_out)} failed when {how} ("
            + "; ".join(f"{self.label(n)}: {why}" for n, why in left_out.items())
            + f"), leaving {rec.num_reg_images()} of {len(self.names)} photos ({self.needed} needed)",
            "take more photos of the scene with more overlap between neighbours (about 60-80 %, small steps "
            "around the object), or film the scene and pass the video file as INPUT",
        )

    def failure(self) -> PipelineError:
        """The error when no attempt passed: what registered at best, and what did not connect."""
        best = max(self.attempts, key=lambda a: a["registered"])
        best_groups = self.groups.get(best["name"], [])
        reg = set(best_groups[0]) if best_groups else set()
        # a photo has "no features" / "no matches" only when no feature set tried found any
        keypoints = {n: max(s[0].get(n, 0) for s in self.summaries.values()) for n in self.names}
        partners = {n: max(s[1].get(n, 0) for s in self.summaries.values()) for n in self.names}
        reasons = _unregistered_reasons(self.names, reg, keypoints, partners)
        separate = [g for g in best_groups[1:] if g]
        in_separate = {n for g in separate for n in g}
        lonely = {n: r for n, r in reasons.items() if n not in in_separate}
        return PipelineError(
            (
                f"structure from motion failed: at best {best['registered']} of {len(self.names)} photos registered "
                f"together (attempt {best['name']}; {self.needed} needed). Every attempt failed its checks: "
                + "; ".join(f"{a['name']}: {', '.join(a['why_not'])}" for a in self.attempts)
                + ". "
                + (f"Registered together: {self.label_all(best_groups[0])}. " if best_groups else "")
                + "".join(f"Did not connect to them (a separate model): {self.label_all(g)}. " for g in separate)
                + (f"Did not connect: {self.describe(lonely)}." if lonely else "")
            ).strip(),
            "take more photos of one scene with more overlap between neighbours (about 60-80 %, small "
            "steps around the object), remove photos of other scenes, or film the scene and pass the "
            "video file as INPUT",
        )

    def result(self, kept: str, undistorted_dir: Path) -> SfmResult:
        """Undistort the kept model into `undistorted_dir` and say what was left out and why."""
        rec = self.models[kept]
        t0 = time.perf_counter()
        reg_names, cams, points, colors, observations = undistort(
            self.pycolmap, rec, self.image_dir, self.names, self.work_dir, undistorted_dir
        )
        self.timings["undistort"] = time.perf_counter() - t0
        sizes = sorted({(int(w), int(h)) for w, h in zip(cams.width, cams.height)}, key=lambda s: s[0] * s[1])
        self.log(
            f"sfm: undistorted {len(reg_names)} images to {undistorted_dir} ("
            + (
                f"{sizes[0][0]}x{sizes[0][1]} pinhole"
                if len(sizes) == 1
                else f"pinhole, {len(sizes)} sizes from {sizes[0][0]}x{sizes[0][1]} to {sizes[-1][0]}x{sizes[-1][1]}"
            )
            + f"), {self.timings['undistort']:.1f} s"
        )
        feature_set = next(f for r, f, _ in LADDER if r == kept)
        record = self.record(kept)
        left_out = {n: f"left out: {why}" for n, why in record.get("left_out", {}).items()}
        unregistered = _unregistered_reasons(self.names, set(reg_names) | set(left_out), *self.summaries[feature_set])
        if unregistered:
            self.log(
                f"sfm: {len(unregistered)} of {len(self.names)} photos left out, they did not connect to the "
                f"others: {self.describe(unregistered)}. If they show this scene, add photos between them and "
                "the rest; otherwise remove them"
            )
        unregistered.update(left_out)
        unregistered = {n: unregistered[n] for n in self.names if n in unregistered}
        error = (
            float(rec.compute_mean_reprojection_error())
            if "relocalised" in record
            else float(record["mean_reprojection_error"])
        )
        return SfmResult(
            names=reg_names,
            cameras=cams,
            points=points,
            point_colors=colors,
            observations=observations,
            unregistered=unregistered,
            rung=kept,
            attempts=self.attempts,
            mean_reprojection_error=error,
            timings=self.timings,
            warnings=self.warnings,
        )


def run_sfm(
    image_dir: Path,
    names: list[str],
    work_dir: Path,
    undistorted_dir: Path,
    options: PosesConfig,
    log: Callable[[str], None] = print,
    labels: dict[str, str] | None = None,
    seed: int = 0,
) -> SfmResult:
    """Poses and sparse points for the photos `names` (file names inside `image_dir`).

    `labels` maps a name to what messages call it (the user's own file, when `image_dir` holds
    converted copies); names without a label are used as they are. `seed`: random seed for pycolmap
    (`set_random_seed`) and every mapper / RANSAC `random_seed`. `options.matcher` must be resolved
    (`PosesConfig.resolved`), not "auto".

    `work_dir` is scratch (databases, sparse models; reused runs are overwritten). Undistorted
    images are written to `undistorted_dir / name` (original file names). Raises PipelineError when
    fewer than 3 photos are given, a photo is missing or unreadable, no attempt of the ladder
    registers enough images and passes its self-checks, or too few remain after the kept model's
    unconfirmed cameras that could not be re-localised are left out.
    """
    import pycolmap

    if options.matcher == "auto":
        raise PipelineError(
            "run_sfm needs an explicit matcher, got 'auto'", "resolve it for the input with PosesConfig.resolved(kind)"
        )
    t_start = time.perf_counter()
    names = list(names)
    if len(set(names)) != len(names):
        raise PipelineError("the list of photos names an image twice", "pass each photo once")
    if len(names) < MIN_IMAGES:
        raise PipelineError(
            f"structure from motion needs at least {MIN_IMAGES} photos of the scene, got {len(names)}",
            "take more photos around the object, each overlapping its neighbours",
        )
    run = _Run(pycolmap, Path(image_dir), names, Path(work_dir), options, log, labels or {}, seed)
    run.work_dir.mkdir(parents=True, exist_ok=True)
    old_level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # COLMAP's INFO/WARNING flood; results are logged here
    try:
        kept = None
        for rung, feature_set, mapper in LADDER:
            if run.attempt(rung, feature_set, mapper) and rung == "incremental":
                kept = rung  # enough overlap for COLMAP's defaults: no cross-check needed
                break
        if kept is None:
            kept = run.cross_check()
        if kept is None:
            raise run.failure()
        result = run.result(kept, Path(undistorted_dir))
    finally:
        pycolmap.logging.minloglevel = old_level
    result.timings["total"] = time.perf_counter() - t_start
    return result
