import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from rtrf.mesh import (
    FALLBACK_LEVEL,
    REFINE_MAX_TURN_DEG,
    DecimationUnavailableError,
    EmptyFieldError,
    FullFieldError,
    MeshOptions,
    MeshResult,
    Photos,
    ViewEvidence,
    best_offsets,
    choose_level,
    decimation_available,
    density_grid,
    enclosed_unseen,
    extract_mesh,
    facing_camera,
    fill_interior_,
    fscore,
    grid_predicate,
    grid_spacing,
    interior,
    inward_ray_colors,
    photo_colors,
    photo_disagreement,
    point_fscore,
    refine_vertices,
    save_mesh,
)
from rtrf.mesh.refine import _pool_rings, _ring_median, _unfold

# Tolerances. Marching cubes places a surface between two grid vertices: on a step density (1e3
# inside, 0 outside) the 0.005 crossing sits at the first vertex outside, so vertices lie within one
# voxel of the true surface (two where a level is chosen or a fill closes gaps), half a voxel out on
# average. Face fractions, F-scores and normal fractions are requirements on the mesh, not measured
# figures; np.allclose / pytest.approx defaults are used where the same float64 formula is compared.
R_SPHERE = 0.5
BOX = torch.tensor([[-0.55, -0.55, -0.55], [0.55, 0.55, 0.55]])


def sphere_density(p: torch.Tensor) -> torch.Tensor:
    return torch.where(p.norm(dim=-1) < R_SPHERE, 1e3, 0.0)


def position_color(p: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    return (p - BOX[0]) / (BOX[1] - BOX[0])


@pytest.fixture(scope="module")
def sphere() -> MeshResult:
    return extract_mesh(sphere_density, position_color, BOX, MeshOptions(resolution=128))


def test_density_grid_vertices_and_chunking():
    box = torch.tensor([[0.0, -1.0, 2.0], [1.0, 1.0, 3.0]])

    def f(p):
        return p[:, 0] + 10 * p[:, 1] + 100 * p[:, 2]

    res = (3, 4, 5)
    grid = density_grid(f, box, res, chunk=7)
    assert grid.shape == res and grid.dtype == np.float32
    xs, ys, zs = (np.linspace(box[0, a].item(), box[1, a].item(), res[a]) for a in range(3))
    ref = xs[:, None, None] + 10 * ys[None, :, None] + 100 * zs[None, None, :]
    assert np.allclose(grid, ref, atol=1e-4)  # float32 values up to 311 (ulp 3e-5) at float32 positions
    assert np.array_equal(grid, density_grid(f, box, res, chunk=1000))
    assert np.allclose(grid_spacing(box, res), [0.5, 2 / 3, 0.25])


def test_sphere_mesh(sphere):
    mesh, stats = sphere.mesh, sphere.stats
    voxel = float(grid_spacing(BOX, 128).max())
    radius = np.linalg.norm(mesh.vertices, axis=1)
    assert np.all(np.abs(radius - R_SPHERE) <= voxel)
    true_volume = 4 / 3 * math.pi * R_SPHERE**3
    assert mesh.volume > 0  # outward winding
    # half a voxel (1.1 / 127 / 2 = 0.0043) outward on average: 3 x 0.0043 / 0.5 = 2.6 % more volume
    assert mesh.volume == pytest.approx(true_volume, rel=0.03)
    assert mesh.is_watertight and stats["watertight"]
    assert stats["faces"] == len(mesh.faces) and stats["vertices"] == len(mesh.vertices)
    assert stats["components_kept"] == 1 and stats["components_dropped"] == 0
    assert stats["resolution"] == [128, 128, 128] and stats["level"] == 0.005
    assert stats["step"] == pytest.approx(float(np.linalg.norm(grid_spacing(BOX, 128))))
    # outward normals, colours from the colour function
    assert np.mean(np.sum(mesh.vertex_normals * mesh.vertices, axis=1) > 0) > 0.99
    colors = mesh.visual.vertex_colors
    # 8-bit colours: the same float32 colour rounded to the nearest level, which can flip at a .5: 1 level
    assert colors.dtype == np.uint8 and colors.shape == (len(mesh.vertices), 4)
    expected = np.round(np.clip(position_color(torch.from_numpy(mesh.vertices).float(), None).numpy(), 0, 1) * 255)
    assert np.abs(colors[:, :3].astype(int) - expected).max() <= 1
    assert np.all(colors[:, 3] == 255)


def test_level_on_alpha_uses_cell_diagonal_step():
    # a smooth field whose alpha crosses the level exactly at radius 0.4
    box = torch.tensor([[-0.6] * 3, [0.6] * 3])
    res = 40
    step = float(np.linalg.norm(grid_spacing(box, res)))
    sigma_at_level = -math.log(1 - 0.005) / step

    def f(p):
        return sigma_at_level * torch.exp(-(p.norm(dim=-1) - 0.4) / 0.05)

    out = extract_mesh(f, None, box, MeshOptions(resolution=res))
    # linear interpolation of an exponential of scale 0.05 over a voxel h = 0.031 misplaces the crossing
    # by at most h^2 / (8 x 0.05) = 2.4e-3: 3 x 2.4e-3 / 0.4 = 1.8 % of the volume
    assert out.mesh.volume == pytest.approx(4 / 3 * math.pi * 0.4**3, rel=0.02)
    assert np.all(out.mesh.visual.vertex_colors == [200, 200, 200, 255])
    # an explicit, 10x larger step moves the surface outwards
    bigger = extract_mesh(f, None, box, MeshOptions(resolution=res, step=10 * step))
    assert bigger.mesh.volume > 1.3 * out.mesh.volume  # r grows by 0.05 ln 10 = 0.115: volume x 2.1


def test_floater_removed():
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    blob = torch.tensor([0.8, 0.8, 0.8])

    def f(p):
        inside = (p.norm(dim=-1) < R_SPHERE) | ((p - blob).norm(dim=-1) < 0.04)
        return torch.where(inside, 1e3, 0.0)

    out = extract_mesh(f, None, box, MeshOptions(resolution=48))
    assert out.stats["components_kept"] == 1 and out.stats["components_dropped"] == 1
    assert out.stats["faces_dropped"] > 0
    assert np.linalg.norm(out.mesh.vertices, axis=1).max() < 0.6  # the sphere plus a voxel; the blob is at 1.39
    kept_all = extract_mesh(f, None, box, MeshOptions(resolution=48, min_component_fraction=0.0))
    assert kept_all.stats["components_kept"] == 2


def test_floater_removal_matches_trimesh_split():
    """The vertex-graph components agree with trimesh's face-adjacency split: same components
    kept, same faces, the kept mesh's vertices exactly those its faces use."""
    from rtrf.mesh.surface import _drop_floaters

    parts = [
        trimesh.creation.icosphere(subdivisions=s, radius=0.1).apply_translation([i, 0, 0])
        for i, s in enumerate([3, 1, 2, 0, 1])
    ]
    mesh = trimesh.util.concatenate(parts)
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    fraction = 0.05
    out, kept, dropped, faces_dropped = _drop_floaters(mesh, fraction)
    sizes = sorted(len(p.faces) for p in mesh.split(only_watertight=False))
    expect = [n for n in sizes if n >= fraction * sum(sizes)]
    assert (kept, dropped) == (len(expect), len(sizes) - len(expect))
    assert faces_dropped == sum(sizes) - sum(expect) and len(out.faces) == sum(expect)
    assert sorted(len(p.faces) for p in out.split(only_watertight=False)) == expect
    assert len(out.vertices) == len(np.unique(out.faces))
    assert out.volume == pytest.approx(sum(p.volume for p in parts if len(p.faces) in expect))


def foggy_sphere(p: torch.Tensor) -> torch.Tensor:
    """A solid sphere of radius 0.5 inside a shell of thin fog (sigma 1) out to radius 0.9."""
    r = p.norm(dim=-1)
    return torch.where(r < R_SPHERE, 1e3, torch.where(r < 0.9, 1.0, 0.0))


def test_level_chosen_from_surface_points_skips_the_fog():
    """With level_alpha None the level comes from points on the true surface: the mesh is the
    sphere (every vertex within two cells of radius 0.5), where the fixed 0.005 meshes the fog's
    outer boundary at radius 0.9; the calibration is recorded with every level it tried."""
    box = torch.tensor([[-1.0] * 3, [1.0] * 3])
    g = torch.Generator().manual_seed(0)
    points = torch.nn.functional.normalize(torch.randn(4000, 3, generator=g), dim=-1) * R_SPHERE
    cell = 2.0 / 47
    fixed = extract_mesh(foggy_sphere, None, box, MeshOptions(resolution=48))
    assert np.abs(np.linalg.norm(fixed.mesh.vertices, axis=1) - 0.9).max() < 2 * cell
    chosen = extract_mesh(
        foggy_sphere,
        None,
        box,
        MeshOptions(resolution=48, level_alpha=None),
        ViewEvidence(surface_points=points.numpy()),
    )
    assert np.abs(np.linalg.norm(chosen.mesh.vertices, axis=1) - R_SPHERE).max() < 2 * cell
    cal = chosen.stats["level_calibration"]
    fog_alpha = 1 - math.exp(-1.0 * chosen.stats["step"])
    assert cal["level"] == chosen.stats["level"] > fog_alpha and cal["fscore"] > 0.95
    assert all(t["level"] > fog_alpha or t["fscore"] < 0.5 for t in cal["tried"])
    assert len(cal["tried"]) >= 5 and cal["points"] == 4000 and cal["stride"] == 1
    assert fixed.stats["level_calibration"] is None


def test_level_falls_back_without_surface_points():
    out = extract_mesh(
        sphere_density,
        None,
        BOX,
        MeshOptions(resolution=16, level_alpha=None),
        ViewEvidence(surface_points=np.zeros((0, 3))),
    )
    assert out.stats["level"] == FALLBACK_LEVEL and out.stats["level_calibration"] is None


def test_choose_level_meshes_a_coarse_grid_on_fine_ones():
    """On a 300^3 grid the tries run on every 2nd vertex (150^3: 300 // CALIBRATION_RESOLUTION),
    and a cube whose faces carry the points scores near 1."""
    alpha = np.zeros((300, 300, 300), np.float32)
    alpha[100:200, 100:200, 100:200] = 0.9
    pts = np.random.default_rng(0).uniform(100, 199, (2000, 3))
    rng = np.random.default_rng(1)
    pts[np.arange(2000), rng.integers(0, 3, 2000)] = rng.choice([99.5, 199.5], 2000)  # on a face of the cube
    cal = choose_level(alpha, np.zeros(3), np.ones(3), pts)
    assert cal["stride"] == 2 and cal["level"] is not None and cal["fscore"] > 0.9


def test_empty_and_full_fields_raise_clear_errors():
    with pytest.raises(EmptyFieldError, match=r"largest alpha .* is 0.*level 0\.005"):
        extract_mesh(lambda p: torch.zeros(len(p)), None, BOX, MeshOptions(resolution=8))
    with pytest.raises(FullFieldError, match=r"smallest alpha .* is 1.*level 0\.005"):
        extract_mesh(lambda p: torch.full((len(p),), 1e4), None, BOX, MeshOptions(resolution=8))
    assert issubclass(EmptyFieldError, ValueError) and issubclass(FullFieldError, ValueError)


def smooth_sphere_density(res: int):
    """A smooth density whose alpha (cell-diagonal step at `res`) crosses 0.005 at radius R_SPHERE."""
    step = float(np.linalg.norm(grid_spacing(BOX, res)))
    sigma_at_level = -math.log(1 - 0.005) / step
    return lambda p: sigma_at_level * torch.exp(-(p.norm(dim=-1) - R_SPHERE) / 0.05)


needs_decimation = pytest.mark.skipif(not decimation_available(), reason="fast-simplification is not installed")


@needs_decimation
def test_max_faces_decimates_a_sphere_within_budget_and_recolours():
    """Decimating a smooth sphere's marching-cubes mesh to 2000 faces: at most 2000 faces, still
    closed with outward winding and the sphere's volume, every vertex within a voxel of the true
    sphere and the surface within a voxel of the full mesh's, colours those of the colour function at the decimated vertices, and the stats record
    the face counts before and after."""
    res, budget = 64, 2000
    voxel = float(grid_spacing(BOX, res).max())
    full = extract_mesh(smooth_sphere_density(res), position_color, BOX, MeshOptions(resolution=res))
    out = extract_mesh(smooth_sphere_density(res), position_color, BOX, MeshOptions(resolution=res, max_faces=budget))
    mesh, stats = out.mesh, out.stats
    assert len(full.mesh.faces) > 4 * budget
    assert 0.5 * budget <= len(mesh.faces) <= budget
    assert stats["faces"] == len(mesh.faces) and stats["vertices"] == len(mesh.vertices)
    assert stats["decimated"] and stats["decimation"] == {
        "max_faces": budget,
        "faces_before": len(full.mesh.faces),
        "faces_after": len(mesh.faces),
        "smoothed": False,
        "within_budget": True,
    }
    assert full.stats["decimation"] is None and not full.stats["decimated"]
    assert mesh.is_watertight and stats["watertight"]
    # requirements that decimation keep the shape: 2 % of volume is a mean shift of a fifth of a voxel
    # (0.0035 on r = 0.5); 3 % against the sphere adds marching cubes' own offset (above)
    assert mesh.volume > 0 and mesh.volume == pytest.approx(full.mesh.volume, rel=0.02)
    assert mesh.volume == pytest.approx(4 / 3 * math.pi * R_SPHERE**3, rel=0.03)
    assert np.abs(np.linalg.norm(mesh.vertices, axis=1) - R_SPHERE).max() <= voxel
    assert fscore(mesh, full.mesh, threshold=voxel, n_samples=20000)["fscore"] > 0.98
    assert np.mean(np.sum(mesh.vertex_normals * mesh.vertices, axis=1) > 0) > 0.99
    colors = mesh.visual.vertex_colors
    assert colors.shape == (len(mesh.vertices), 4) and np.all(colors[:, 3] == 255)
    expected = np.round(np.clip(position_color(torch.from_numpy(mesh.vertices).float(), None).numpy(), 0, 1) * 255)
    assert np.abs(colors[:, :3].astype(int) - expected).max() <= 1


@needs_decimation
def test_max_faces_on_a_voxel_staircase_goes_through_smoothing():
    """A binary density's marching-cubes mesh is a voxel staircase that quadric collapse alone
    cannot take down to the budget; the Taubin fallback does, and stays on the sphere."""
    res, budget = 32, 500
    voxel = float(grid_spacing(BOX, res).max())
    out = extract_mesh(sphere_density, position_color, BOX, MeshOptions(resolution=res, max_faces=budget))
    assert len(out.mesh.faces) <= budget and out.stats["decimated"]
    assert out.stats["decimation"]["smoothed"] and out.stats["decimation"]["within_budget"]
    assert out.mesh.is_watertight and out.mesh.volume > 0
    assert np.abs(np.linalg.norm(out.mesh.vertices, axis=1) - R_SPHERE).max() <= 1.5 * voxel
    expected = np.round(position_color(torch.from_numpy(out.mesh.vertices).float(), None).numpy().clip(0, 1) * 255)
    assert np.abs(out.mesh.visual.vertex_colors[:, :3].astype(int) - expected).max() <= 1


def test_max_faces_zero_or_above_the_count_leaves_the_mesh_untouched():
    """max_faces=0 means no decimation (the mesh equals the one without a budget); a budget above
    the face count keeps every face and says so."""
    base = extract_mesh(sphere_density, position_color, BOX, MeshOptions(resolution=24))
    zero = extract_mesh(sphere_density, position_color, BOX, MeshOptions(resolution=24, max_faces=0))
    assert np.array_equal(zero.mesh.vertices, base.mesh.vertices) and np.array_equal(zero.mesh.faces, base.mesh.faces)
    assert np.array_equal(zero.mesh.visual.vertex_colors, base.mesh.visual.vertex_colors)
    assert zero.stats["decimation"] is None and not zero.stats["decimated"]
    if decimation_available():
        big = extract_mesh(sphere_density, position_color, BOX, MeshOptions(resolution=24, max_faces=10**6))
        assert np.array_equal(big.mesh.faces, base.mesh.faces) and not big.stats["decimated"]
        n = len(base.mesh.faces)
        assert big.stats["decimation"] == {
            "max_faces": 10**6,
            "faces_before": n,
            "faces_after": n,
            "smoothed": False,
            "within_budget": True,
        }
    with pytest.raises(ValueError, match="at least 4"):
        extract_mesh(sphere_density, None, BOX, MeshOptions(resolution=24, max_faces=3))


def test_max_faces_without_the_backend_fails_up_front(monkeypatch):
    """Without fast-simplification a budget fails before the field is sampled, naming the package."""
    import rtrf.mesh.export

    monkeypatch.setattr(rtrf.mesh.export, "decimation_available", lambda: False)
    calls = []

    def density(p):
        calls.append(len(p))
        return sphere_density(p)

    with pytest.raises(DecimationUnavailableError, match="fast-simplification"):
        extract_mesh(density, None, BOX, MeshOptions(resolution=24, max_faces=500))
    assert calls == []
    extract_mesh(density, None, BOX, MeshOptions(resolution=24, max_faces=0))  # no budget, no backend needed


def _stage_params(*overrides):
    from pipeline.config import load_config, parse_set
    from pipeline.stages import Plan, build_stages

    plan = Plan(load_config(overrides=[parse_set(o) for o in overrides]), Path("x"), "blender")
    return {s.name: (s.version, s.params(plan), s.libraries) for s in build_stages(plan)}


def test_mesh_max_faces_changes_only_the_mesh_stage_key():
    """mesh.max_faces reaches the mesh stage's parameters (so its cache key) and no other stage's;
    the decimator's version joins the mesh key only when a budget is set. (Report, downstream,
    re-runs because the mesh entry's content changes.)"""
    base = _stage_params()
    budget = _stage_params("mesh.max_faces=20000")
    assert base["mesh"][1]["max_faces"] == 0 and budget["mesh"][1]["max_faces"] == 20000
    assert {k for k in base if base[k] != budget[k]} == {"mesh"}
    assert "fast-simplification" in budget["mesh"][2] and "fast-simplification" not in base["mesh"][2]


def test_mesh_stage_passes_the_budget_and_reports_a_missing_backend(monkeypatch, tmp_path):
    """run_mesh hands mesh.max_faces to extract_mesh (0 as None), writes the decimation into
    mesh.json, and turns a missing decimator into a PipelineError with the fix."""
    import json
    from types import SimpleNamespace

    import pipeline.stages.mesh as stage
    import rtrf.mesh.trained as trained
    from pipeline.config import MeshConfig
    from pipeline.errors import PipelineError
    from pipeline.handoffs import Views

    class Model:
        aabb = BOX
        field = None

    class Cams:
        centers = np.zeros((1, 3))

    Views(
        train=["a"],
        heldout=[],
        train_index=[0],
        heldout_index=[],
        strategy="spread",
        heldout_source="every posed view not chosen for training",
    ).save(tmp_path)
    scene = SimpleNamespace(normalized_from_capture=np.eye(4).tolist())  # the one field run_mesh reads here
    monkeypatch.setattr(stage, "load_scene", lambda entry: (scene, Cams()))
    monkeypatch.setattr(stage, "load_trained", lambda entry, device: (Model(), None))
    passed = {}

    def fake_extract(density, color_fn, aabb, options, views, device):
        max_faces = options.max_faces
        passed["max_faces"] = max_faces
        if max_faces is None:
            return extract_mesh(sphere_density, None, BOX, MeshOptions(resolution=16))
        if not decimation_available():
            raise DecimationUnavailableError("max_faces needs fast-simplification")
        return extract_mesh(sphere_density, None, BOX, MeshOptions(resolution=16, max_faces=max_faces))

    monkeypatch.setattr(trained, "extract_mesh", fake_extract)
    monkeypatch.setattr(
        trained, "color_vertices", lambda mesh, *a: {"from_photos": 0, "from_field": len(mesh.vertices)}
    )

    def params(max_faces=0):
        return stage.MeshStageConfig(
            MeshConfig(
                resolution=16,
                level_alpha=0.005,
                min_component_fraction=0.02,
                fill_radius=0.0,
                frame="normalized",
                max_faces=max_faces,
                colors="field",
                refine=0.0,
                smooth=0,
            ),
            device="cpu",
        )

    logs = []
    stage.run_mesh(tmp_path, tmp_path, tmp_path, tmp_path, tmp_path, params(), logs.append)
    assert passed["max_faces"] is None
    assert json.loads((tmp_path / "mesh.json").read_text())["decimation"] is None
    if decimation_available():
        stage.run_mesh(tmp_path, tmp_path, tmp_path, tmp_path, tmp_path, params(max_faces=100), logs.append)
        dec = json.loads((tmp_path / "mesh.json").read_text())["decimation"]
        assert passed["max_faces"] == 100 and dec["max_faces"] == 100 and dec["faces_after"] <= 100
        assert any(line.startswith("decimation to at most 100 faces") for line in logs)
    monkeypatch.setattr(
        trained,
        "extract_mesh",
        lambda *a, **k: (_ for _ in ()).throw(DecimationUnavailableError("max_faces needs fast-simplification")),
    )
    with pytest.raises(PipelineError, match="fast-simplification"):
        stage.run_mesh(tmp_path, tmp_path, tmp_path, tmp_path, tmp_path, params(max_faces=100), logs.append)


def test_inward_ray_colors_builds_rays_in_chunks():
    calls = []

    def render_fn(origins, dirs, near, far):
        calls.append((origins.clone(), dirs.clone(), near, far))
        return torch.sigmoid(origins)

    v = np.random.default_rng(0).normal(size=(10, 3))
    n = 3.0 * v  # not unit on purpose
    rgb = inward_ray_colors(render_fn, v, n, offset=0.1, length=0.3, chunk=4)
    assert rgb.shape == (10, 3) and rgb.dtype == np.float32
    assert [len(c[0]) for c in calls] == [4, 4, 2]
    origins = torch.cat([c[0] for c in calls]).numpy()
    dirs = torch.cat([c[1] for c in calls]).numpy()
    unit = v / np.linalg.norm(v, axis=1, keepdims=True)
    # float32 rays of float64 inputs of magnitude < 4: half an ulp 2.4e-7, a few ops: 1e-6
    assert np.allclose(origins, v + 0.1 * unit, atol=1e-6)
    assert np.allclose(dirs, -unit, atol=1e-6)
    assert all(c[2] == 0.0 and c[3] == pytest.approx(0.3) for c in calls)

    # as a colour function of extract_mesh: rays start outside the sphere and point inwards
    seen = []

    def render_colour(origins, dirs, near, far):
        seen.append((origins.norm(dim=-1).min().item(), (dirs * origins).sum(-1).max().item()))
        return torch.full((len(origins), 3), 0.5)

    out = extract_mesh(
        sphere_density, lambda p, d: inward_ray_colors(render_colour, p, -d, 0.05, 0.1), BOX, MeshOptions(resolution=24)
    )
    assert min(s[0] for s in seen) > R_SPHERE
    assert max(s[1] for s in seen) < 0
    assert np.all(out.mesh.visual.vertex_colors[:, :3] == 128)


def test_facing_camera_picks_the_most_frontal_view():
    """A floor point (normal +z) is coloured from the camera above it, a wall point (normal +x)
    from the one in front of it; the directions are unit vectors toward those cameras."""
    centres = torch.tensor([[0.0, 0.0, 5.0], [5.0, 0.0, 1.0], [-4.0, 3.0, 0.5]])
    points = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    normals = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-0.6, 0.8, 0.0]])
    d = facing_camera(points, normals, centres)
    expect = torch.nn.functional.normalize(centres[[0, 1, 2]] - points, dim=-1)
    assert torch.allclose(d, expect, atol=1e-6)  # float32 unit vectors by two code paths: a few ulp (6e-8)


def test_ply_round_trip_and_glb(sphere, tmp_path):
    ply, glb = tmp_path / "m.ply", tmp_path / "m.glb"
    save_mesh(sphere.mesh, ply, glb)
    assert ply.read_bytes().startswith(b"ply\nformat binary_little_endian")
    loaded = trimesh.load(ply)
    assert len(loaded.vertices) == len(sphere.mesh.vertices)
    assert np.array_equal(loaded.visual.vertex_colors, sphere.mesh.visual.vertex_colors)
    scene = trimesh.load(glb)
    geom = list(scene.geometry.values())[0] if isinstance(scene, trimesh.Scene) else scene
    assert len(geom.vertices) == len(sphere.mesh.vertices)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.glb", "m.ply"]  # no temporaries left


def test_save_mesh_transform(sphere, tmp_path):
    angle = np.radians(30)
    t = np.eye(4)
    t[:3, :3] = 2.0 * np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    t[:3, 3] = [1.0, -2.0, 3.0]
    before = sphere.mesh.vertices.copy()
    written = save_mesh(sphere.mesh, tmp_path / "t.ply", transform=t)
    assert np.array_equal(sphere.mesh.vertices, before)  # input untouched
    loaded = trimesh.load(tmp_path / "t.ply")
    expected = before @ t[:3, :3].T + t[:3, 3]
    assert np.allclose(loaded.vertices, expected, atol=1e-5)  # PLY stores float32: half an ulp at 4 is 2.4e-7
    assert np.allclose(written.vertices, expected)
    assert loaded.volume == pytest.approx(8 * sphere.mesh.volume, rel=1e-4)  # float32 vertices: ~1e-7 relative
    with pytest.raises(ValueError, match="similarity"):
        save_mesh(sphere.mesh, tmp_path / "bad.ply", transform=np.diag([1.0, 2.0, 1.0, 1.0]))


def test_fscore(sphere):
    same = fscore(sphere.mesh, sphere.mesh, threshold=0.005, n_samples=20000)
    assert same["precision"] == same["recall"] == same["fscore"] == 1.0
    shifted = sphere.mesh.copy()
    shifted.apply_translation([0.05, 0.0, 0.0])
    moved = fscore(shifted, sphere.mesh, threshold=0.005, n_samples=20000)
    assert moved["fscore"] < 0.5  # shifted by ten thresholds: few points within one
    assert 0.0 <= moved["precision"] <= 1.0 and 0.0 <= moved["recall"] <= 1.0


def _shell(n: int = 40, r_in: float = 12.0, r_out: float = 15.0, hole: float = 0.0) -> np.ndarray:
    """bool (n, n, n): a spherical shell of voxels about the centre, with a round hole of radius
    `hole` voxels where it crosses the +x axis."""
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1) - (n - 1) / 2
    r = np.linalg.norm(ijk, axis=-1)
    shell = (r >= r_in) & (r <= r_out)
    return shell & ~((np.linalg.norm(ijk[..., 1:], axis=-1) <= hole) & (ijk[..., 0] > 0))


def test_interior_fills_a_hollow_that_leaks_through_a_small_hole_only():
    """A closed shell's hollow is enclosed; one with a 2-voxel hole leaks at radius 0 and is enclosed
    once gaps up to 2 x 2 voxels are closed, not one with an 8-voxel opening; a free voxel (a
    camera) inside keeps it open; a cavity in a solid that fills the whole grid is enclosed (space
    beyond the grid is open), unless a camera is in it."""
    centre = (20, 20, 20)
    inner_ball = float(_shell(r_in=0, r_out=11.99).sum())
    closed = interior(_shell(), 0)
    assert closed[centre] and closed.sum() == inner_ball
    holed = _shell(hole=2)
    assert not interior(holed, 0)[centre]
    filled = interior(holed, 2)
    assert filled[centre] and filled.sum() >= 0.95 * closed.sum()  # a requirement: the hole's rim may stay open
    assert not filled[0, 0, 0] and not (filled & holed).any()
    assert not interior(_shell(hole=8), 2)[centre]
    assert not interior(holed, 2, free=np.array([centre]))[centre]
    block = ~_shell(8, 0, 2)
    assert (interior(block, 1) == ~block).all()
    assert not interior(block, 1, free=np.array([(4, 4, 4)])).any()


def _radius(n: int = 40) -> np.ndarray:
    """(n, n, n): each voxel's distance from the grid's centre, in voxels."""
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1) - (n - 1) / 2
    return np.linalg.norm(ijk, axis=-1)


def test_enclosed_unseen_space_is_the_inside_of_a_shell_whatever_its_hole():
    """A shell with an 8-voxel hole, which no gap closing seals, seen from outside only: the hollow
    and the hole's channel are walled in by the shell and the seen space, so enclosed; holding a
    camera, it is not. Under a slab that the views see from above only, the unseen space reaches
    the grid's border: not enclosed."""
    centre = (20, 20, 20)
    holed = _shell(hole=8)
    outside = _radius() > 15
    assert not interior(holed, 2)[centre]
    inside = enclosed_unseen(holed, outside)
    assert inside[centre] and inside[34, 20, 20]  # the centre, and the hole's channel
    assert (inside == (~holed & ~outside)).all()
    assert not enclosed_unseen(holed, outside, free=np.array([centre])).any()
    slab = np.zeros((40, 40, 40), bool)
    slab[:, :, 18:20] = True
    above = np.zeros_like(slab)
    above[:, :, 20:] = True
    assert not enclosed_unseen(slab, above).any()
    nothing = np.zeros_like(slab)  # extreme grids: nothing to enclose
    assert not enclosed_unseen(nothing, nothing).any() and not enclosed_unseen(~nothing, nothing).any()
    assert not enclosed_unseen(nothing, ~nothing).any()


def test_fill_closes_a_holed_shell_only_where_its_inside_is_faint():
    """fill_interior_ with `seen`: a shell (alpha 1) with a hole too wide to close, seen from
    outside, around an inside of faint alpha (above FILL_LEVEL, below the level) is filled, all
    of it; the same shell around an empty inside (alpha 0, as under an object no view sees) is
    left open; without `seen` neither hollow is filled."""
    from rtrf.mesh import FILL_LEVEL

    r = _radius()
    holed, outside = _shell(hole=8), r > 15
    for inside_alpha, filled in ((0.5 * (FILL_LEVEL + 0.5), True), (0.0, False)):
        alpha = np.where(holed, 1.0, np.where(r < 12, inside_alpha, 0.0)).astype(np.float32)
        plain = alpha.copy()
        closed = fill_interior_(plain, 0.5, np.zeros(3), np.ones(3), 2.0)  # nooks at the hole's rim
        assert plain[20, 20, 20] == inside_alpha  # the hole is too wide to close
        n = fill_interior_(alpha, 0.5, np.zeros(3), np.ones(3), 2.0, seen=outside)
        assert bool(alpha[20, 20, 20] == 1.0) == filled and (n > closed) == filled
        if filled:  # the whole inside; the hole's channel, empty, stays a dimple
            assert (alpha[r < 12] == 1.0).all() and (alpha[34, 20, 20] == 0.0)


def test_grid_predicate_evaluates_every_stride_th_vertex_and_copies_the_nearest():
    """With stride 3 the predicate is called on vertices [3i, 3j, 3k] only (in chunks), which keep
    its exact value; every other vertex takes its nearest evaluated one's."""
    calls = []

    def above(p):
        calls.append(len(p))
        return p[:, 0] + 0.3 * p[:, 1] > 5.0

    origin, spacing = np.array([1.0, 0.0, -1.0]), np.array([0.5, 1.0, 2.0])
    full = grid_predicate(above, origin, spacing, (13, 7, 5))
    coarse = grid_predicate(above, origin, spacing, (13, 7, 5), stride=3, chunk=7)
    assert full.shape == coarse.shape == (13, 7, 5) and sum(calls[1:]) == 5 * 3 * 2 and max(calls[1:]) <= 7
    assert (coarse[::3, ::3, ::3] == full[::3, ::3, ::3]).all()
    for i, nearest in ((1, 0), (2, 3), (4, 3), (5, 6), (10, 9), (11, 12)):
        assert (coarse[i] == coarse[nearest]).all()
    assert not (coarse == full).all()


def test_mesh_of_a_hollow_shell_is_its_outer_surface_only():
    """A field that is opaque only in a shell 0.4 < r < 0.5 (what a radiance field learns of a solid
    ball) with a small hole: without the fill the mesh has the inner wall too; with it every vertex
    lies on the outer sphere and the volume is the ball's."""

    def shell(p):
        r = p.norm(dim=-1)
        hole = (p[:, 1:].norm(dim=-1) < 0.04) & (p[:, 0] > 0)
        return torch.where((r > 0.4) & (r < R_SPHERE) & ~hole, 1e3, 0.0)

    voxel = float(grid_spacing(BOX, 64).max())
    plain = extract_mesh(shell, None, BOX, MeshOptions(resolution=64)).mesh
    # the inner wall: its share of the area is 0.4^2 / (0.4^2 + 0.5^2) = 0.39, so more than 0.3
    assert np.mean(np.linalg.norm(plain.vertices, axis=1) < 0.45) > 0.3
    filled = extract_mesh(shell, None, BOX, MeshOptions(resolution=64, fill_radius=3 * voxel))
    radius = np.linalg.norm(filled.mesh.vertices, axis=1)
    assert np.all(np.abs(radius - R_SPHERE) <= 2 * voxel)
    # a requirement: the filled ball's volume, to two voxels of surface offset (3 x 2 x 0.0087 / 0.5 = 10 %
    # at worst, half a voxel on average as above): 5 %
    assert filled.mesh.volume == pytest.approx(4 / 3 * math.pi * R_SPHERE**3, rel=0.05)
    assert filled.stats["interior_filled_voxels"] > 0


def test_mesh_of_a_hollow_ball_with_a_wide_hole_is_its_outer_surface_given_what_views_see():
    """A shell 0.4 < r < 0.5 with a hole 0.15 wide, too wide for the gap closing, around a faint
    inside (alpha between FILL_LEVEL and the level): the fill alone leaves the inner wall; given
    `seen` (views that see everything outside the ball), the inside is filled and every vertex
    lies on the outer sphere."""
    from rtrf.mesh import FILL_LEVEL, density_to_alpha_

    voxel = float(grid_spacing(BOX, 64).max())
    step = float(np.linalg.norm(grid_spacing(BOX, 64)))
    faint = -math.log(1 - 0.5 * (FILL_LEVEL + 0.5)) / step  # sigma whose alpha per step lies between

    def holed_ball(p):
        r = p.norm(dim=-1)
        hole = (p[:, 1:].norm(dim=-1) < 0.15) & (p[:, 0] > 0)
        return torch.where((r > 0.4) & (r < R_SPHERE) & ~hole, 1e3, torch.where(r < R_SPHERE, faint, 0.0))

    alpha = density_to_alpha_(density_grid(holed_ball, BOX, 64), step)
    assert FILL_LEVEL < float(np.median(alpha[alpha < 0.5][alpha[alpha < 0.5] > 0])) < 0.5  # the premise
    options = MeshOptions(resolution=64, level_alpha=0.5, fill_radius=3 * voxel)
    plain = extract_mesh(holed_ball, None, BOX, options).mesh
    assert np.mean(np.linalg.norm(plain.vertices, axis=1) < 0.45) > 0.3  # the inner wall, as above
    seen = lambda p: np.linalg.norm(p, axis=1) > R_SPHERE + voxel
    filled = extract_mesh(holed_ball, None, BOX, options, ViewEvidence(seen=seen))
    assert np.all(np.abs(np.linalg.norm(filled.mesh.vertices, axis=1) - R_SPHERE) <= 2 * voxel)
    assert filled.mesh.volume == pytest.approx(4 / 3 * math.pi * R_SPHERE**3, rel=0.05)  # as above


def test_precision_counts_only_the_checked_points():
    """point_fscore with `checked`: precision over those points only (1 when none), recall unchanged."""
    truth = np.zeros((1, 3))
    pred = np.array([[0.0, 0.0, 0.05], [5.0, 0.0, 0.0]])
    assert point_fscore(pred, truth, 0.1)["precision"] == 0.5
    only_near = point_fscore(pred, truth, 0.1, checked=np.array([True, False]))
    assert only_near["precision"] == 1.0 and only_near["recall"] == 1.0
    assert point_fscore(pred, truth, 0.1, checked=np.zeros(2, bool))["precision"] == 1.0


def test_rendered_views_check_what_the_views_see():
    """render_depth on a view of a wall at distance 2 over its left half (sky on the right):
    the points lie on the wall; a point in front of the wall, on it, or anywhere in front of the
    sky can be checked; one behind the wall, behind the camera or outside the image cannot."""
    from rtrf.camera_paths import look_at
    from rtrf.cameras import Cameras
    from rtrf.mesh import render_depth

    cams = Cameras(look_at((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))[None], 20.0, 20.0, 10.0, 10.0, 20, 20)

    class Model:
        def render_camera(self, sub, k):
            o, d = (t.numpy() for t in sub.rays(k))
            wall = np.zeros((20, 20), bool)
            wall[:, :10] = True
            dist = 2.0 / d[:, 2].reshape(20, 20)  # the plane z = 2 along each ray
            return {"acc": wall.astype(float), "median_depth": np.where(wall, dist, 0.0)}

    views = render_depth(Model(), cams, [0], max_side=20)
    points, checkable = views.points(), views.checkable
    assert len(points) == 200 and np.allclose(points[:, 2], 2.0, atol=1e-5)  # float32 rays: ulp at 2 is 2.4e-7
    ray_left = np.array([-0.3, 0.0, 1.0])  # through the wall half (camera x axis = world x, image u grows with x)
    ray_right = np.array([0.3, 0.0, 1.0])
    probes = np.array([ray_left * 1.5, ray_left * 2.0, ray_left * 2.5, ray_right * 9.0, -ray_left, [5.0, 0.0, 1.0]])
    assert checkable(probes, 0.05).tolist() == [True, True, False, True, False, False]


def test_a_box_full_but_for_an_enclosed_pocket_has_no_surface_once_filled():
    """Stiff case: density everywhere but in a closed pocket at the centre. Without the fill the
    pocket's wall is meshed; with it the filled grid crosses no level: `extract_mesh` raises
    FullFieldError (not scikit-image's ValueError) and `level_surface` gives an empty mesh."""
    from rtrf.mesh import density_to_alpha_, level_surface

    def pocket(p):
        return torch.where(p.norm(dim=-1) < 0.2, 0.0, 1e3)

    assert len(extract_mesh(pocket, None, BOX, MeshOptions(resolution=24, level_alpha=0.5)).mesh.faces) > 0
    with pytest.raises(FullFieldError, match="enclosed"):
        extract_mesh(pocket, None, BOX, MeshOptions(resolution=24, level_alpha=0.5, fill_radius=0.05))
    spacing = grid_spacing(BOX, 24)
    alpha = density_to_alpha_(density_grid(pocket, BOX, 24), float(np.linalg.norm(spacing)))
    assert len(level_surface(alpha, 0.5, BOX[0].numpy(), spacing, fill_radius=0.05).faces) == 0


def _cameras(eyes, size: int = 20, focal: float = 20.0):
    from rtrf.camera_paths import look_at
    from rtrf.cameras import Cameras

    c2w = np.stack([look_at(e, (0.0, 0.0, 2.0), (0.0, -1.0, 0.0)) for e in eyes])
    return Cameras(c2w, focal, focal, size / 2, size / 2, size, size)


def test_photo_colors_read_the_pixel_each_point_projects_to():
    """A photo whose colour encodes the pixel (r = u / W, g = v / H): points on the plane z = 2 at
    pixel centres get exactly their pixel's colour, and a point between four centres their mean."""
    cams = _cameras([(0.0, 0.0, 0.0)])
    v, u = np.mgrid[0:20, 0:20] + 0.5
    image = np.stack([u / 20, v / 20, np.full_like(u, 0.5), np.ones_like(u)], -1).astype(np.float32)
    o, d = (t.numpy().astype(np.float64) for t in cams.rays(0))
    pick = [0, 21, 210, 399]
    points = o[pick] + d[pick] * (2.0 / d[pick, 2:3])
    between = np.array([[0.0, 0.0, 2.0]])  # the image centre: the corner of four pixels
    normals = np.tile([0.0, 0.0, -1.0], (5, 1))  # facing the camera
    rgb, seen = photo_colors(
        np.concatenate([points, between]), normals, Photos(cams, [image], lambda k, p: np.ones(len(p), bool))
    )
    assert seen.all()
    # float32 colours through a bilinear lookup of a few ops: ~1e-7; 1e-6 (here and below)
    np.testing.assert_allclose(rgb[:4], image.reshape(-1, 4)[pick, :3], atol=1e-6)
    np.testing.assert_allclose(rgb[4], [0.5, 0.5, 0.5], atol=1e-6)


def test_photo_colors_weigh_views_by_pixels_per_area_and_skip_what_they_cannot_see():
    """Two photos of uniform colour A (frontal, distance 2, opaque) and B (from 45 degrees, distance
    2 sqrt 2, alpha 1/2): a point on the wall takes their mean weighted by (f cos / distance)^2 and
    by alpha, 1/4 and 1/16 x 1/2, so 8/9 A + 1/9 B. A photo does not count where its view is blocked, where the surface faces
    away from it, or where its pixel is transparent (alpha 0); premultiplied colour is divided by
    alpha; a point no photo sees is reported unseen."""
    cams = _cameras([(0.0, 0.0, 0.0), (2.0, 0.0, 0.0)])
    a, b = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    img_a = np.concatenate([np.broadcast_to(a, (20, 20, 3)), np.ones((20, 20, 1))], -1).astype(np.float32)
    img_b = np.concatenate([np.broadcast_to(b * 0.5, (20, 20, 3)), np.full((20, 20, 1), 0.5)], -1).astype(np.float32)
    p = np.array([[0.0, 0.0, 2.0]] * 4)
    n = np.array([[0.0, 0.0, -1.0]] * 3 + [[0.0, 0.0, 1.0]])  # the last faces away from both
    everyone = lambda k, q: np.ones(len(q), bool)
    rgb, seen = photo_colors(p, n, Photos(cams, [img_a, img_b], everyone))
    np.testing.assert_allclose(rgb[0], (8 * a + b) / 9, atol=1e-6)
    assert seen.tolist() == [True, True, True, False] and rgb[3].tolist() == [0, 0, 0]
    # photo B blocked for the first point only
    rgb, _ = photo_colors(p[:1], n[:1], Photos(cams, [img_a, img_b], lambda k, q: np.full(len(q), k == 0)))
    np.testing.assert_allclose(rgb[0], a, atol=1e-6)
    # photo A transparent there: B alone, its premultiplied colour divided by its alpha
    clear = img_a.copy()
    clear[..., 3] = 0.0
    clear[..., :3] = 0.0
    rgb, seen = photo_colors(p[:1], n[:1], Photos(cams, [clear, img_b], everyone))
    assert seen[0]
    np.testing.assert_allclose(rgb[0], b, atol=1e-6)


def _wall_photos(cams, texture) -> list[np.ndarray]:
    """Photos (H, W, 4), alpha 1, of the wall z = 2 coloured by texture(x, y) -> (N, 3)."""
    photos = []
    for k in range(len(cams)):
        o, d = (t.numpy().astype(np.float64) for t in cams.rays(k))
        p = o + d * ((2.0 - o[:, 2:3]) / d[:, 2:3])
        rgb = texture(p[:, 0], p[:, 1]).reshape(int(cams.height[k]), int(cams.width[k]), 3)
        photos.append(np.concatenate([rgb, np.ones_like(rgb[..., :1])], -1).astype(np.float32))
    return photos


def _stripes(x, y):
    return np.stack(
        [0.5 + 0.4 * np.sin(11 * x) * np.cos(9 * y), 0.5 + 0.4 * np.sin(8 * y + 2 * x), np.full_like(x, 0.5)], -1
    )


def _flat(x, y):
    return np.full(x.shape + (3,), 0.5)


EVERYONE = staticmethod(lambda k, q: np.ones(len(q), bool)).__func__


def photo_offsets(points, normals, cams, images, visible, max_offset):
    """Point by point (no mesh to pool over): `best_offsets` of `photo_disagreement`."""
    return best_offsets(*photo_disagreement(points, normals, Photos(cams, images, visible), max_offset))


def test_photo_offsets_find_the_textured_wall_and_leave_what_they_cannot_judge():
    """Three photos of a textured wall at z = 2: points 0.03 in front of it (or 0.02 behind) move
    back onto it to within a quarter of the search step; points on a wall without texture, points
    only one photo sees, and points whose wall lies beyond the search range stay."""
    cams = _cameras([(-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], size=96, focal=96.0)
    photos = _wall_photos(cams, _stripes)
    xy = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 7), np.linspace(-0.3, 0.3, 7)), -1).reshape(-1, 2)
    depth = np.where(np.arange(len(xy)) % 2 == 0, 2.0 - 0.03, 2.0 + 0.02)
    points = np.column_stack([xy, depth])
    normals = np.tile([0.0, 0.0, -1.0], (len(points), 1))  # facing the cameras
    offsets, moved = photo_offsets(points, normals, cams, iter(photos), EVERYONE, max_offset=0.1)
    assert moved.all()
    step = 0.2 / 40
    # p + t n back on z = 2 to a quarter of the search step (the docstring's requirement)
    np.testing.assert_allclose(points[:, 2] - offsets, 2.0, atol=0.25 * step)
    # no texture: no clear minimum
    offsets, moved = photo_offsets(points, normals, cams, _wall_photos(cams, _flat), EVERYONE, max_offset=0.1)
    assert not moved.any() and not offsets.any()
    # one photo sees them: nothing to compare
    offsets, moved = photo_offsets(points, normals, cams, photos, lambda k, q: np.full(len(q), k == 1), max_offset=0.1)
    assert not moved.any()
    # the wall lies 0.03 away, beyond a search range of 0.02: the best offset is at its end
    offsets, moved = photo_offsets(points[::2], normals[::2], cams, photos, EVERYONE, max_offset=0.02)
    assert not moved.any()
    with pytest.raises(ValueError, match="max_offset"):
        photo_offsets(points, normals, cams, photos, EVERYONE, max_offset=0.0)


def test_photo_offsets_ignore_transparent_pixels():
    """An alpha photo transparent over the wall's left half: a point there is judged by the two
    other photos only, exactly as if the first did not see it, and still finds the wall; a point
    on the right half is judged by all three."""
    cams = _cameras([(-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], size=96, focal=96.0)
    photos = _wall_photos(cams, _stripes)
    photos[0][:, :48] = 0.0  # premultiplied colour and alpha 0
    points = np.array([[-0.1, 0.05, 1.97], [0.1, -0.05, 1.97]])
    normals = np.tile([0.0, 0.0, -1.0], (2, 1))
    offsets, moved = photo_offsets(points, normals, cams, photos, EVERYONE, max_offset=0.1)
    assert moved.all()
    np.testing.assert_allclose(points[:, 2] - offsets, 2.0, atol=0.005)  # one search step (0.2 / 40)
    without_first, _ = photo_offsets(points, normals, cams, photos, lambda k, q: np.full(len(q), k > 0), max_offset=0.1)
    # the same float64 sums, the transparent photo's terms exactly 0: equal but for reassociation (1e-12);
    # with a third photo the offset changes by far more than any rounding (1e-6)
    assert offsets[0] == pytest.approx(without_first[0], abs=1e-12)
    assert abs(offsets[1] - without_first[1]) > 1e-6


def test_refine_vertices_puts_a_displaced_wall_back_and_keeps_its_faces():
    """A grid mesh of the wall pushed towards the cameras by 0.02-0.04 (a smooth tilt): every vertex
    ends on the wall (each judged with its neighbours), the faces are unchanged, and the stats
    count the moved vertices. Given a wrong offset at the centre, the median with its neighbours
    takes where they put the surface, not their offsets."""
    cams = _cameras([(-1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], size=96, focal=96.0)
    photos = _wall_photos(cams, _stripes)
    n = 9
    g = np.linspace(-0.3, 0.3, n)
    x, y = np.meshgrid(g, g)
    verts = np.column_stack([x.ravel(), y.ravel(), 1.97 + 0.0333 * x.ravel()])
    quads = [(i * n + j, i * n + j + 1, (i + 1) * n + j) for i in range(n - 1) for j in range(n - 1)]
    quads += [(i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j) for i in range(n - 1) for j in range(n - 1)]
    mesh = trimesh.Trimesh(verts, np.array(quads), process=False)
    if mesh.vertex_normals[0, 2] > 0:  # wind the faces towards the cameras
        mesh.faces = mesh.faces[:, ::-1]
    faces = mesh.faces.copy()
    wrong = (2.0 - verts[:, 2]) / mesh.vertex_normals[:, 2]  # the offsets along n that reach z = 2
    wrong[40] = 0.5 * wrong[40]
    mended = _ring_median(mesh, wrong, np.ones(n * n, bool))
    # neighbours' offsets differ by the tilt over one spacing, 0.0333 x 0.075 = 0.0025: 0.003
    assert mended[40] == pytest.approx(wrong[41], abs=0.003)
    stats = refine_vertices(mesh, Photos(cams, photos, EVERYONE), max_offset=0.1)
    assert stats["moved"] == n * n and 0.02 < stats["median_offset"] < 0.04  # the push: 0.03 +- 0.01
    np.testing.assert_allclose(mesh.vertices[:, 2], 2.0, atol=0.004)  # within a search step (0.005)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_pool_rings_averages_each_vertex_with_its_neighbours_where_they_have_samples():
    """On a path of three vertices 0-1-2, one ring: vertex 0 averages itself and 1, vertex 1 all
    three; a NaN sample is left out of the mean, and a vertex whose whole ring lacks a sample stays NaN."""
    mesh = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [5, 5, 5]], [[0, 1, 2]], process=False)
    cost = np.array([[1.0, 2.0, 6.0, np.nan], [np.nan, 4.0, 8.0, np.nan]], np.float32)
    out = _pool_rings(mesh, cost, 1)
    # means of small integers: exact in float32, so assert_allclose's rtol 1e-7 (here and below)
    np.testing.assert_allclose(out[:, :3], [[3.0, 3.0, 3.0], [6.0, 6.0, 6.0]])  # a triangle: all neighbours
    assert np.isnan(out[:, 3]).all()
    path = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]], [[0, 1, 3], [1, 2, 3]], process=False)
    out = _pool_rings(path, cost, 1)  # vertex 0 and 2 are not neighbours
    np.testing.assert_allclose(out[0, :3], [1.5, 3.0, 4.0])
    np.testing.assert_allclose(out[1, :3], [4.0, 6.0, 6.0])


def test_unfold_shrinks_offsets_that_would_fold_faces_and_keeps_the_rest():
    """A flat grid whose centre vertex would jump 3 cells out of the plane, and a neighbour 2 cells
    in: the faces around them would fold; after `_unfold` no face turns by more than
    REFINE_MAX_TURN_DEG, the offsets of vertices away from them are untouched, and offsets that
    fold nothing pass unchanged."""
    n = 9
    g = np.arange(n, dtype=np.float64)
    x, y = np.meshgrid(g, g)
    verts = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    faces = np.array(
        [(i * n + j, i * n + j + 1, (i + 1) * n + j) for i in range(n - 1) for j in range(n - 1)]
        + [(i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j) for i in range(n - 1) for j in range(n - 1)]
    )
    normals = np.tile([0.0, 0.0, 1.0], (n * n, 1))
    gentle = 0.1 * np.sin(verts[:, 0])  # turns faces by at most ~6 degrees
    np.testing.assert_array_equal(_unfold(faces, verts, normals, gentle), gentle)
    wild = gentle.copy()
    wild[40], wild[41] = 3.0, -2.0
    out = _unfold(faces, verts, normals, wild)
    q = verts + out[:, None] * normals
    n1 = np.cross(q[faces[:, 1]] - q[faces[:, 0]], q[faces[:, 2]] - q[faces[:, 0]])
    cos = n1[:, 2] / np.linalg.norm(n1, axis=1)
    assert cos.min() > math.cos(math.radians(REFINE_MAX_TURN_DEG))
    far = np.linalg.norm(verts - verts[40], axis=1) > 3
    np.testing.assert_array_equal(out[far], wild[far])
    assert abs(out[40]) < 3.0 and abs(out[41]) < 2.0
