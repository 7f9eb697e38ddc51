"""The COLMAP database of one feature set: SIFT extraction (one shared camera per group of photos
from the same camera), matching with two-view verification, and what the database holds
(keypoints, verified partners, a pair's inlier matches)."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import PipelineError

from .options import PosesConfig
from .retrieval import write_retrieval_pairs


def _extraction_options(pycolmap, options: PosesConfig, sparse: bool):
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size = options.max_image_size
    ext.use_gpu = False
    ext.sift.max_num_features = options.max_num_features
    if sparse:
        ext.sift.estimate_affine_shape = True
        ext.sift.domain_size_pooling = True
        ext.sift.peak_threshold = 0.004
    return ext


def extract(
    pycolmap, db_path: Path, image_dir: Path, groups: list[list[str]], options: PosesConfig, seed: int, sparse: bool
) -> None:
    """SIFT features of every photo into `db_path`, one shared camera per group (`camera_groups`)."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    for group in groups:
        pycolmap.set_random_seed(seed)
        pycolmap.extract_features(
            database_path=str(db_path),
            image_path=str(image_dir),
            image_names=list(group),
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=reader,
            extraction_options=_extraction_options(pycolmap, options, sparse),
            device=pycolmap.Device.cpu,
        )


def match(pycolmap, db_path: Path, options: PosesConfig, seed: int, sparse: bool) -> str:
    """Match the photos of `db_path` and verify each pair's two-view geometry; returns the matcher
    and the pairs it tried, in words for the log. The sparse feature set is matched exhaustively
    whatever `options.matcher` says: it runs when COLMAP's defaults failed, when every pair may count."""
    pycolmap.set_random_seed(seed)
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    if sparse:
        matching.guided_matching = True
        verification.min_num_inliers = 10
    db = pycolmap.Database.open(str(db_path))
    try:
        n = db.num_images()
    finally:
        db.close()
    run, pairing = pycolmap.match_exhaustive, pycolmap.ExhaustivePairingOptions()
    tried = f"exhaustive matching of every pair ({n * (n - 1) // 2})"
    if options.matcher == "sequential":
        run, pairing = pycolmap.match_sequential, pycolmap.SequentialPairingOptions()
        tried = "sequential matching of each photo with the next ones in name order"
    elif options.matcher == "retrieval" and not sparse and options.retrieval_neighbours < n - 1:
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = str(db_path.with_suffix(".pairs.txt"))
        listed = write_retrieval_pairs(pycolmap, db_path, options.retrieval_neighbours, Path(pairing.match_list_path))
        run = pycolmap.match_image_pairs
        tried = (
            f"retrieval matching of {listed} of {n * (n - 1) // 2} pairs "
            f"(each photo with its {options.retrieval_neighbours} most similar)"
        )
    run(
        str(db_path),
        matching_options=matching,
        pairing_options=pairing,
        verification_options=verification,
        device=pycolmap.Device.cpu,
    )
    return tried


def database_summary(pycolmap, db_path: Path, min_inliers: int) -> tuple[dict[str, int], dict[str, int], int]:
    """(keypoints per image name, verified partners per image name, number of verified pairs)."""
    db = pycolmap.Database.open(str(db_path))
    try:
        images = db.read_all_images()
        name_of = {im.image_id: im.name for im in images}
        keypoints = {im.name: db.num_keypoints_for_image(im.image_id) for im in images}
        partners = {im.name: 0 for im in images}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
        n_pairs = 0
        for pair_id, n_in in zip(pair_ids, inliers):
            if n_in < min_inliers:
                continue
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            n_pairs += 1
            partners[name_of[id1]] += 1
            partners[name_of[id2]] += 1
    finally:
        db.close()
    return keypoints, partners, n_pairs


def camera_groups(image_dir: Path, names: list[str]) -> list[list[str]]:
    """The photos grouped by the camera that took them: same pixel size and same EXIF make, model
    and focal length (missing EXIF counts as equal). Each group gets one shared COLMAP camera; the
    groups are in order of their first photo, each in input order."""
    from PIL import Image, UnidentifiedImageError

    missing = [n for n in names if not (image_dir / n).is_file()]
    if missing:
        raise PipelineError(
            f"{len(missing)} photo(s) not found in {image_dir}: {', '.join(missing[:10])}",
            "check the image folder and the list of names",
        )
    groups: dict[tuple, list[str]] = {}
    for n in names:
        try:
            with Image.open(image_dir / n) as im:
                exif = im.getexif()
                focal = exif.get_ifd(0x8769).get(0x920A) if exif else None  # Exif IFD FocalLength
                key = (
                    im.size,
                    exif.get(0x010F) if exif else None,
                    exif.get(0x0110) if exif else None,
                    None if focal is None else float(focal),
                )
        except (UnidentifiedImageError, OSError) as e:
            raise PipelineError(
                f"{image_dir / n} is not a readable image ({e})", "remove it from the folder or convert it to JPEG/PNG"
            ) from e
        groups.setdefault(key, []).append(n)
    return list(groups.values())
