"""report: one self-contained HTML page (images, plots and videos embedded) that explains the run."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ..cache import MANIFEST, TIMINGS
from ..config import ReportConfig
from ..handoffs import Ingest, MeshSummary, Metrics, Poses, Scene, TrainSummary, Views
from .common import read_image
from .spec import StageSpec, image_entry


def _img_tag(data: bytes, mime: str = "image/png", alt: str = "", width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return f'<img alt="{html.escape(alt)}"{w} src="data:{mime};base64,{base64.b64encode(data).decode()}">'


def _fig_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def error_time_plot(log: list[dict]) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [r for r in log if r.get("psnr") is not None]
    ax.plot([r["wall_s"] for r in steps], [r["psnr"] for r in steps], label="training batch PSNR", lw=1)
    held = [r for r in log if r.get("heldout_psnr") is not None]
    if held:
        ax.plot(
            [r["wall_s"] for r in held], [r["heldout_psnr"] for r in held], "o-", label="held-out PSNR (log subset)"
        )
    ax.set_xlabel("training wall time (s)")
    ax.set_ylabel("PSNR (dB)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    data = _fig_png(fig)
    plt.close(fig)
    return data


def mesh_preview(ply: Path) -> bytes:
    import trimesh

    plt = _plt()
    mesh = trimesh.load(ply, process=False)
    v = np.asarray(mesh.vertices)
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0
    rng = np.random.default_rng(0)
    pick = rng.choice(len(v), min(len(v), 40000), replace=False)
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(v[pick, 0], v[pick, 1], v[pick, 2], c=colors[pick], s=0.5, depthshade=False)
    ax.set_box_aspect(np.ptp(v, 0) + 1e-9)
    ax.set_axis_off()
    fig.tight_layout()
    data = _fig_png(fig)
    plt.close(fig)
    return data


def _table(rows: list[list], head: list[str]) -> str:
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>")
    return "\n".join(out) + "</table>"


def _fmt(x, nd=2):
    return "-" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))


def _capture(inputs: dict[str, Path]) -> str:
    ingest = Ingest.load(inputs["ingest"])
    cap = [
        f"<p>{len(ingest.images)} images accepted, {len(ingest.rejected)} rejected, "
        f"{len(ingest.skipped_non_images or [])} non-image files skipped.</p>"
    ]
    if ingest.rejected:
        cap.append(_table([[r["file"], r["reason"]] for r in ingest.rejected], ["file", "reason"]))
    if "poses" in inputs:
        poses = Poses.load(inputs["poses"])
        attempt_s = json.loads((inputs["poses"] / TIMINGS).read_text())["attempts"]
        cap.append(
            f"<p>Structure from motion registered <b>{poses.registered} of {poses.total}</b> photos "
            f"({poses.rung} mapping, mean reprojection error {poses.mean_reprojection_error_px:.2f} px, "
            f"{poses.points} sparse points).</p>"
        )
        if poses.unregistered:
            cap.append(_table([[k, v] for k, v in poses.unregistered.items()], ["photo", "why not registered"]))
        cap.append(
            _table(
                [
                    [
                        a.get("name"),
                        a.get("registered"),
                        _fmt(a.get("mean_reprojection_error")),
                        _fmt(a.get("mean_track_length")),
                        "yes" if a.get("passed") else "; ".join(a.get("why_not", [])),
                        _fmt(attempt_s.get(a.get("name")), 1),
                    ]
                    for a in poses.attempts
                ],
                ["attempt", "registered", "reproj. px", "track length", "passed checks", "s"],
            )
        )
        for w in poses.warnings:
            cap.append(f"<p class=warn>{html.escape(w)}</p>")
    else:
        cap.append(f"<p>Posed dataset ({html.escape(ingest.format or '')}): structure from motion was not needed.</p>")
    return "\n".join(cap)


def _mesh_section(entry: Path) -> str:
    m = MeshSummary.load(entry)
    dec = m.decimation
    dec_text = (
        ""
        if not dec
        else (
            f" (budget {dec['max_faces']:,}: "
            + (
                f"decimated from {dec['faces_before']:,}"
                if dec["faces_after"] < dec["faces_before"]
                else "not decimated"
            )
            + ("" if dec["within_budget"] else ", budget not reached")
            + ")"
        )
    )
    cal = m.level_calibration
    level_text = f"level alpha {m.level:g}" + (
        f" (chosen by agreement with the training views' rendered depth, F-score {cal['fscore']:.2f})"
        if cal and cal.get("level") is not None
        else ""
    )
    col = m.colors
    color_text = (
        f"vertex colours: {col['from_photos'] / m.vertices:.1%} from the training photos, "
        f"{col['from_field'] / m.vertices:.1%} from the field"
    )
    ref = m.refined
    if ref:
        color_text += f", {ref['moved'] / m.vertices:.1%} of the vertices moved to where the training photos agree"
    check = m.heldout_check
    if check and check["mean_abs_error"] is not None:
        color_text += (
            f"; its colours differ from {check['photos']} held-out photos by "
            f"{check['mean_abs_error']:.3f} on average (0..1)"
        )
    return (
        f"<p>{m.vertices:,} vertices, {m.faces:,} faces{dec_text}, watertight: {m.watertight}, "
        f"{m.components_dropped} floater component(s) dropped, {level_text}, "
        f"resolution {m.resolution}, {m.frame} frame, {color_text}. Files: mesh.ply, mesh.glb.</p>"
        + _img_tag(mesh_preview(entry / "mesh.ply"), alt="mesh preview")
    )


def _cameras_section(views_entry: Path) -> str:
    """The training and held-out views and the cameras seen from above."""
    views = Views.load(views_entry)
    return (
        f"<p>{len(views.train)} training views ({views.strategy}), "
        f"{len(views.heldout)} held out ({html.escape(views.heldout_source)}).</p>"
        + _img_tag((views_entry / "cameras_top.png").read_bytes(), alt="cameras from above")
    )


def _training_section(train_entry: Path, train: TrainSummary) -> str:
    """Held-out PSNR against training time, the run's figures and its logged events."""
    log_records = [json.loads(line) for line in (train_entry / "train_log.jsonl").read_text().splitlines()]
    events = [r for r in log_records if "event" in r]
    return (
        _img_tag(error_time_plot(log_records), alt="PSNR against training time")
        + f"<p>{train.steps} steps in {train.train_seconds:.0f} s on {train.device} "
        f"(ended by the {html.escape(train.limit_text())}), "
        f"{train.parameters:,} parameters, {_fmt(train.rays_per_s, 0)} rays/s, "
        f"{_fmt(train.samples_per_ray, 1)} samples per ray, {train.skipped_steps} skipped steps.</p>"
        + _table([[r["step"], r["wall_s"], r["event"]] for r in events], ["step", "s", "event"])
    )


def _thumbnail(inputs: dict[str, Path], scene: Scene, metrics: Metrics, view: dict, render: Path) -> str:
    """One held-out view's ground truth beside its render, as a captioned figure."""
    r = iio.imread(render)
    gt = read_image(
        image_entry(inputs) / scene.files[scene.names.index(view["name"])], (r.shape[1], r.shape[0]), metrics.background
    )
    both = np.concatenate([(gt * 255 + 0.5).astype(np.uint8), r[..., :3]], 1)
    return (
        f"<figure>{_img_tag(iio.imwrite('<bytes>', both, extension='.png'), alt=view['name'], width=min(800, both.shape[1]))}"
        f"<figcaption>{html.escape(view['name'])}: ground truth | render, {view['psnr']:.2f} dB</figcaption></figure>"
    )


def _heldout_section(inputs: dict[str, Path], metrics: Metrics, thumbnails: int) -> str:
    """The mean held-out error, `thumbnails` views evenly spread shown beside their ground truth,
    and a table of every view's error."""
    rows, thumbs = [], []
    scene = Scene.load(inputs["frame"])
    n_shown = min(thumbnails, len(metrics.views))
    pick = set(np.linspace(0, len(metrics.views) - 1, n_shown).astype(int).tolist()) if metrics.views else set()
    for k, v in enumerate(metrics.views):
        rows.append([v["name"], _fmt(v["psnr"]), _fmt(v["ssim"], 3)] + ([_fmt(v["time"], 3)] if "time" in v else []))
        render = inputs["evaluate"] / v["file"]
        if k in pick and render.exists():
            thumbs.append(_thumbnail(inputs, scene, metrics, v, render))
    mean = metrics.mean
    return (
        f"<p>Mean over {metrics.n_views} views: <b>PSNR {_fmt(mean['psnr'])} dB</b>, SSIM {_fmt(mean['ssim'], 3)}; "
        f"LPIPS {html.escape(metrics.lpips)}. Image size {metrics.image_size}, background {metrics.background}.</p>"
        + "".join(thumbs)
        + _table(rows, ["view", "PSNR (dB)", "SSIM"] + (["time"] if any("time" in v for v in metrics.views) else []))
    )


def _videos_section(video_entry: Path) -> str:
    """Every video of the run, embedded."""
    vids = []
    for name in sorted(p.name for p in video_entry.glob("*.mp4")):
        data = base64.b64encode((video_entry / name).read_bytes()).decode()
        vids.append(
            f'<figure><video controls loop muted width="480" src="data:video/mp4;base64,{data}"></video>'
            f"<figcaption>{name}</figcaption></figure>"
        )
    return "".join(vids)


def _stages_section(inputs: dict[str, Path]) -> str:
    """Each input stage's run time, creation date and cache key, from its manifest."""
    stage_rows = []
    for name, entry in inputs.items():
        man = json.loads((entry / MANIFEST).read_text())
        stage_rows.append([name, _fmt(man.get("seconds"), 1), man.get("created", ""), man.get("key", "")[:12]])
    return _table(stage_rows, ["stage", "seconds (when it ran)", "created", "cache key"])


def _bullets(items: list[str]) -> str:
    return "<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in items) + "</ul>"


def _page(sections: list[tuple[str, str]], metrics: Metrics, train: TrainSummary) -> str:
    """The whole HTML page: a headline figure, then each (title, html) section in order."""
    body = "\n".join(f'<section id="{t.lower().replace(" ", "-")}"><h2>{t}</h2>\n{c}\n</section>' for t, c in sections)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>rtrf-pipeline report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}} table{{border-collapse:collapse;margin:.5em 0}}
td,th{{border:1px solid #ccc;padding:2px 8px;font-size:13px}} figure{{display:inline-block;margin:4px}} .warn{{color:#a40}}</style>
</head><body><h1>rtrf-pipeline report</h1>
<p>Held-out PSNR <b>{_fmt(metrics.mean["psnr"])} dB</b> over {metrics.n_views} views, trained {train.steps} steps in {train.train_seconds:.0f} s.</p>
{body}</body></html>"""


def run_report(inputs: dict[str, Path], out: Path, params: ReportConfig, log) -> dict:
    """report.html: the run's sections in page order, each from the stage entries in `inputs`."""
    train = TrainSummary.load(inputs["train"])
    metrics = Metrics.load(inputs["evaluate"])
    sections = [
        ("Capture", _capture(inputs)),
        ("Cameras", _cameras_section(inputs["views"])),
        ("Error against time", _training_section(inputs["train"], train)),
        ("Held-out views", _heldout_section(inputs, metrics, params.thumbnails)),
    ]
    if "mesh" in inputs:
        sections.append(("Mesh", _mesh_section(inputs["mesh"])))
    if "video" in inputs:
        sections.append(("Videos", _videos_section(inputs["video"])))
    sections.append(("Stages", _stages_section(inputs)))
    sections.append(("Left out", _bullets(train.left_out)))
    if train.kept:  # what this scene needs that another would not (outside space, time), and why
        sections.append(("Kept", _bullets(train.kept)))
    page = _page(sections, metrics, train)
    (out / "report.html").write_text(page)
    log(f"report.html: {len(sections)} sections, {len(page) / 1e6:.1f} MB")
    return {"sections": [t for t, _ in sections]}


SPEC = StageSpec(
    # version 2: says which limit ended training; version 3: where the mesh's colours came from;
    # version 4: how many vertices the photos moved, and the mesh's held-out check
    "report",
    4,
    lambda plan: (
        ["ingest"] + (["poses"] if plan.needs_sfm else []) + ["frame", "views", "train", "evaluate", "mesh", "video"]
    ),
    lambda plan: plan.config.report,
    lambda ctx, cfg: run_report(ctx.inputs, ctx.out, cfg, ctx.log),
    outputs=("report.html",),
    shown=("report.html",),
    libraries=lambda plan: ["matplotlib"],
)
