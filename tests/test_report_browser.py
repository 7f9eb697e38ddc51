"""The HTML report in a real browser: headless Chromium loads a report built by the report stage,
and every section, heading, image and video is there, decoded, embedded (data: URIs) and visible in
a screenshot, with nothing fetched from elsewhere. The checks are those of
benchmarks/report_screenshot.py (loaded from there); they skip when no Chromium is on PATH
(Debian: apt-get install chromium).

The report is built from small stage entries written here (the files each upstream stage leaves),
so the browser check costs seconds, not a pipeline run.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
TITLES = ["Capture", "Cameras", "Error against time", "Held-out views", "Mesh", "Videos", "Stages", "Left out"]
IDS = ["capture", "cameras", "error-against-time", "held-out-views", "mesh", "videos", "stages", "left-out"]


def _load_checker():
    spec = importlib.util.spec_from_file_location("report_screenshot", ROOT / "benchmarks" / "report_screenshot.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


checker = _load_checker()


@pytest.fixture(scope="module")
def chromium() -> str:
    path = checker.find_chromium()
    if path is None:
        pytest.skip(
            f"no Chromium on PATH (looked for {', '.join(checker.CHROMIUM_NAMES)}; Debian: apt-get install chromium)"
        )
    return path


def _png(path: Path, rgb: np.ndarray) -> None:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, rgb, extension=".png")


def _pattern(h: int, w: int, seed: int) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    rng = np.random.default_rng(seed)
    img = np.stack([x * 255 // max(1, w - 1), y * 255 // max(1, h - 1), rng.integers(0, 256, (h, w))], -1)
    return img.astype(np.uint8)


def _entry(root: Path, name: str, key: str) -> Path:
    entry = root / name
    entry.mkdir(parents=True)
    (entry / "manifest.json").write_text(
        json.dumps({"key": key * 16, "seconds": 1.5, "created": "2026-01-01 00:00:00"})
    )
    return entry


def build_report(root: Path) -> tuple[Path, dict]:
    """report.html from run_report over hand-written entries of a posed 8-view capture: 4 training
    and 4 held-out views, a training log with events, renders, a coloured mesh, two H.264 videos."""
    import trimesh

    from pipeline.config import ReportConfig
    from pipeline.handoffs import Ingest, MeshSummary, Metrics, Scene, TrainSummary, Views
    from pipeline.stages.report import run_report
    from pipeline.video import write_video
    from rtrf.mesh import save_mesh

    names = [f"r_{i}" for i in range(8)]
    train, held = names[:4], names[4:]
    inputs = {n: _entry(root, n, n[0]) for n in ("ingest", "frame", "views", "train", "evaluate", "mesh", "video")}
    for i, n in enumerate(names):
        _png(inputs["ingest"] / "images" / f"{n}.png", _pattern(30, 40, i))
    Ingest(
        "posed", [{"name": n, "file": f"images/{n}.png"} for n in names], [], 800, format="blender", skipped_entries=[]
    ).save(inputs["ingest"])
    Scene(
        names=names,
        files=[f"images/{n}.png" for n in names],
        stems=names,
        split=["train"] * 4 + ["test"] * 4,
        background="white",
        format="blender",
        times=None,
        aabb=[[-1.0] * 3, [1.0] * 3],
        normalized_from_capture=np.eye(4).tolist(),
        up=[0.0, 0.0, 1.0],
        cameras=[],
        notes=[],
    ).save(inputs["frame"])
    Views(
        train=train,
        heldout=held,
        train_index=[0, 1, 2, 3],
        heldout_index=[4, 5, 6, 7],
        strategy="spread",
        heldout_source="the test split",
    ).save(inputs["views"])
    _png(inputs["views"] / "cameras_top.png", _pattern(60, 60, 100))
    TrainSummary(
        steps=40,
        train_seconds=12.0,
        stopped_by="time budget",
        step_limit=5000,
        time_budget_s=12.0,
        stage_seconds_this_run=12.5,
        parameters=12345,
        final_train_psnr=18.0,
        final_heldout_psnr=14.0,
        rays_per_s=2000.0,
        samples_per_ray=20.5,
        skipped_steps=0,
        background="white",
        training_background="white",
        device="cpu",
        resolution=[20, 20, 20],
        left_out=["time axes: none, the scene is static"],
        image_size=[40, 30],
    ).save(inputs["train"])
    log = [{"step": s, "wall_s": 0.3 * s, "psnr": 10 + 0.2 * s} for s in range(1, 41)]
    log += [
        {"step": 20, "wall_s": 6.0, "heldout_psnr": 12.0},
        {"step": 40, "wall_s": 12.0, "heldout_psnr": 14.0},
        {"step": 20, "wall_s": 6.0, "event": "grid upsampled to [20, 20, 20]"},
    ]
    (inputs["train"] / "train_log.jsonl").write_text("\n".join(json.dumps(r) for r in log) + "\n")
    views = []
    for i, n in enumerate(held):
        _png(inputs["evaluate"] / "renders" / f"{n}.png", _pattern(30, 40, 50 + i))
        views.append({"name": n, "psnr": 14.0 + i, "ssim": 0.5, "file": f"renders/{n}.png"})
    Metrics(
        mean={"psnr": 15.5, "ssim": 0.5, "lpips": None},
        lpips="unavailable here",
        n_views=4,
        every=1,
        image_size=[40, 30],
        background="white",
        heldout_source="the test split",
        views=views,
    ).save(inputs["evaluate"])
    sphere = trimesh.creation.icosphere(subdivisions=3)
    colours = np.concatenate(
        [((sphere.vertices + 1) * 127.5).astype(np.uint8), np.full((len(sphere.vertices), 1), 255, np.uint8)], 1
    )
    save_mesh(
        trimesh.Trimesh(sphere.vertices, sphere.faces, vertex_colors=colours, process=False),
        inputs["mesh"] / "mesh.ply",
    )
    MeshSummary(
        {
            "vertices": len(sphere.vertices),
            "faces": len(sphere.faces),
            "watertight": True,
            "components_dropped": 0,
            "level": 0.005,
            "level_calibration": None,
            "resolution": [32, 32, 32],
            "decimation": {
                "max_faces": 1000,
                "faces_before": 4000,
                "faces_after": len(sphere.faces),
                "smoothed": False,
                "within_budget": True,
            },
        },
        frame="capture",
        colors={"from_photos": len(sphere.vertices) - 42, "from_field": 42},
        refined={"moved": len(sphere.vertices) // 2, "median_offset": 0.01, "max_offset": 0.02},
        heldout_check={"mean_abs_error": 0.0432, "pairs": 1000, "photos": 3, "views": [1, 2, 3]},
        volume=4.0,
        bounds=[[-1.0] * 3, [1.0] * 3],
    ).save(inputs["mesh"])
    for name, seed in (("turntable.mp4", 0), ("turntable_depth.mp4", 1)):
        write_video(inputs["video"] / name, [_pattern(32, 48, seed + k) for k in range(6)], fps=6)
    out = root / "report"
    out.mkdir()
    summary = run_report(inputs, out, ReportConfig(thumbnails=2), lambda msg: None)
    return out / "report.html", summary


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, dict]:
    return build_report(tmp_path_factory.mktemp("report"))


def test_report_loads_completely_in_headless_chromium(chromium, report, tmp_path):
    """Every section and heading is in the DOM Chromium builds; each <img> (cameras, error plot, two
    held-out thumbnails, mesh preview) and each <video> has a data: URI source the browser decoded;
    the page fetched nothing; the screenshot is not one colour and no image or video region in it is."""
    path, summary = report
    assert summary["sections"] == TITLES
    shot = tmp_path / "shot.png"
    res = checker.check_report(path, shot, chromium=chromium)
    assert res.problems == [], res.summary()
    assert res.sections == IDS
    assert res.headings == ["rtrf-pipeline report"] + TITLES
    tags = [t for t, _ in res.sources]
    assert tags.count("img") == len(res.images) == 5 and tags.count("video") == len(res.videos) == 2
    assert all(src.startswith(("data:image/png;base64,", "data:video/mp4;base64,")) for _, src in res.sources)
    assert [im["alt"] for im in res.images] == [
        "cameras from above",
        "PSNR against training time",
        "r_4",
        "r_7",
        "mesh preview",
    ]
    assert all(im["natural"][0] > 0 for im in res.images)
    assert all(v["size"] == [48, 32] and v["error"] is None for v in res.videos)
    assert res.resources == []
    assert res.screenshot == shot and shot.is_file()
    assert res.screenshot_size[0] == checker.WIDTH and res.screenshot_size[1] >= res.height > 1000
    assert res.screenshot_colours > 100 and res.blank_regions == []  # rendered images and plots, not a blank page
    assert "decimated from 4,000" in path.read_text()
    assert (
        "vertex colours: 93.5% from the training photos, 6.5% from the field, 50.0% of the vertices moved to "
        "where the training photos agree; its colours differ from 3 held-out photos by 0.043 on average"
    ) in path.read_text()
    assert "ended by the 12 s budget, at step 40 of 5000" in path.read_text()


def test_the_browser_check_catches_missing_and_outside_resources(chromium, report, tmp_path):
    """The same check on a broken copy of the page: a section removed, an image pointing at a file
    beside the page (missing once the page is copied), one at a web address (the network is cut
    off) and a corrupt data: URI are each reported."""
    path, _ = report
    page = path.read_text()
    start, end = page.index('<section id="stages">'), page.index("</section>", page.index('<section id="stages">'))
    page = page[:start] + page[end + len("</section>") :]
    page = page.replace(
        "</body>",
        '<img alt="beside" src="plot.png"><img alt="web" src="http://example.com/a.png">'
        '<img alt="corrupt" src="data:image/png;base64,iVBORw0KGgoAAAA"></body>',
    )
    broken = tmp_path / "broken.html"
    broken.write_text(page)
    _png(tmp_path / "plot.png", _pattern(20, 20, 7))  # beside the original page, not beside the copy
    res = checker.check_report(broken, chromium=chromium)
    assert "stages" not in res.sections and len(res.sections) == len(IDS) - 1
    text = "\n".join(res.problems)
    assert "src is not a data: URI: plot.png" in text and "src is not a data: URI: http://example.com/a.png" in text
    for alt in ("beside", "web", "corrupt"):
        assert f"('{alt}') was not decoded" in text, text
    assert res.screenshot is None  # no path given: checked, then removed
