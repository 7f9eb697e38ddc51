"""Structure from motion with pycolmap (4.2.x): photos -> undistorted pinhole cameras + sparse points.

Modules: ``options`` (settings, result), ``database`` (features, matches), ``retrieval`` (which
pairs to match: each photo's most similar), ``mapping`` (the mappers), ``checks`` (self-checks,
cross-confirmation), ``relocalise`` (doubted cameras), ``undistort`` (the kept model to PINHOLE
images) and ``ladder`` (``run_sfm``).

A ladder of attempts:

1. ``incremental``: default SIFT features, default matching of the pairs ``options.matcher`` chooses,
   default incremental mapper. When it registers enough images and passes its self-checks it is
   kept: COLMAP's defaults are reliable when the photos overlap well.
2. ``sparse``: the sparse-set preset (COLMAP FAQ): SIFT with affine shape estimation, domain size
   pooling and peak threshold 0.004 (its own feature extraction), guided matching of every pair,
   relaxed two-view and initial-pair thresholds, registration thresholds that still refuse weak poses.
3. ``global``: the global (GLOMAP) mapper on the sparse preset's features and matches.
4. ``global-default``: the global mapper on the default features, a third, independent opinion.

When the defaults fail, all of 2-4 run, because "registered" is not "right": on a 10-photo orbit
the sparse preset registered 10/10 with one camera 123 degrees off and passed every check that
looks at one model alone. Self-checks per attempt (``checks.check``): enough registered images
(``min_registered_fraction``, at least 3), mean reprojection error, mean track length, enough
sparse points per image, every registered camera sees most of its observed points in front of it,
every registered camera looks toward the points' centroid. Among the attempts that pass,
``checks.consensus`` keeps one that the other attempts confirm camera by camera, the one closest to all
others, and reports every disagreement in ``SfmResult.warnings``. A kept camera that no other
attempt confirms is re-localised against the confirmed cameras' points (``relocalise``: absolute
pose with RANSAC, then bundle adjustment) and kept only when that pose passes its checks;
otherwise it is left out, named in the log, the warnings and ``SfmResult.unregistered``.

The kept model is undistorted to PINHOLE with ``pycolmap.undistort_images``; the undistorted images
are written to ``undistorted_dir`` under their original file names (``undistorted_dir / name``,
same format, JPEG at quality 100), sized as the returned cameras say. Poses are converted to the
project's convention: c2w = inverse([cam_from_world; 0 0 0 1]), OpenCV axes.
"""

from .ladder import run_sfm
from .options import PosesConfig, SfmResult

__all__ = ["PosesConfig", "SfmResult", "run_sfm"]
