"""Coloured triangle meshes from a density field: dense grid, marching cubes, floaters, colours.

The field is given as two callables that take and return torch tensors on `device`:
`density_fn` (`grid.DensityFn`: world points -> sigma per world unit) and `color_fn`
(`color.ColorFn`: points and inward directions -> rgb in 0..1). The library takes tensors, arrays
and `Cameras` and returns arrays and meshes; it knows no files but the PLY / GLB it writes.

One job per module:

- `grid`: the field sampled on a regular grid and turned into alpha; predicates on the grid;
- `fill`: the inside of the surface (`interior`, `enclosed_unseen`, `fill_interior_`);
- `surface`: marching cubes of a level and floater removal (`level_surface`);
- `level`: the level chosen against points on the surface (`choose_level`);
- `extract`: the whole extraction (`extract_mesh`, `MeshOptions`, `ViewEvidence`);
- `color`: vertex colours from the field or the photos (`photo_colors`, `color_vertices`);
- `refine`: vertices moved to where the photos agree (`refine_vertices`), Taubin smoothing;
- `score`: F-scores against a truth and colour agreement with held-out photos;
- `export`: decimation to a face budget and PLY / GLB files;
- `views`: the training views rendered small (`RenderedViews`, `render_depth`) and a trained
  model's density (`occupied_density`);
- `trained`: the mesh of a trained model from these (`mesh_model`).
"""

from .color import (
    DEFAULT_GREY,
    ColorFn,
    Photos,
    RenderFn,
    bilinear,
    color_vertices,
    facing_camera,
    inward_ray_colors,
    photo_colors,
    vertex_colors,
)
from .export import TAUBIN_ITERATIONS, DecimationUnavailableError, decimate_mesh, decimation_available, save_mesh
from .extract import EmptyFieldError, FullFieldError, MeshOptions, MeshResult, ViewEvidence, extract_mesh
from .fill import FILL_LEVEL, enclosed_unseen, fill_interior_, interior
from .grid import DensityFn, density_grid, density_to_alpha_, grid_predicate, grid_spacing
from .level import CALIBRATION_RESOLUTION, FALLBACK_LEVEL, LEVEL_CANDIDATES, choose_level
from .refine import (
    REFINE_MAX_TURN_DEG,
    REFINE_MIN_CONTRAST,
    REFINE_MIN_DIP,
    REFINE_POOL_RINGS,
    REFINE_STEPS,
    REFINE_UNFOLD_HALVINGS,
    best_offsets,
    photo_disagreement,
    refine_vertices,
    smooth,
)
from .score import HELDOUT_CHECK_VIEWS, fscore, heldout_check, photo_agreement, point_fscore
from .surface import level_surface
from .trained import ModelMesh, ModelMeshOptions, PhotoReader, mesh_model
from .views import (
    CALIBRATION_MAX_SIDE,
    PHOTO_DEPTH_TOLERANCE,
    SURFACE_MIN_OPACITY,
    RenderedViews,
    occupied_density,
    render_depth,
)

__all__ = [
    "CALIBRATION_MAX_SIDE",
    "CALIBRATION_RESOLUTION",
    "DEFAULT_GREY",
    "FALLBACK_LEVEL",
    "FILL_LEVEL",
    "HELDOUT_CHECK_VIEWS",
    "LEVEL_CANDIDATES",
    "PHOTO_DEPTH_TOLERANCE",
    "REFINE_MAX_TURN_DEG",
    "REFINE_MIN_CONTRAST",
    "REFINE_MIN_DIP",
    "REFINE_POOL_RINGS",
    "REFINE_STEPS",
    "REFINE_UNFOLD_HALVINGS",
    "SURFACE_MIN_OPACITY",
    "TAUBIN_ITERATIONS",
    "ColorFn",
    "DecimationUnavailableError",
    "DensityFn",
    "EmptyFieldError",
    "FullFieldError",
    "MeshOptions",
    "MeshResult",
    "ModelMesh",
    "ModelMeshOptions",
    "PhotoReader",
    "RenderFn",
    "RenderedViews",
    "ViewEvidence",
    "best_offsets",
    "bilinear",
    "choose_level",
    "color_vertices",
    "decimate_mesh",
    "decimation_available",
    "density_grid",
    "density_to_alpha_",
    "enclosed_unseen",
    "extract_mesh",
    "facing_camera",
    "fill_interior_",
    "fscore",
    "grid_predicate",
    "grid_spacing",
    "heldout_check",
    "inward_ray_colors",
    "interior",
    "level_surface",
    "mesh_model",
    "occupied_density",
    "photo_agreement",
    "Photos",
    "photo_colors",
    "photo_disagreement",
    "point_fscore",
    "refine_vertices",
    "render_depth",
    "save_mesh",
    "smooth",
    "vertex_colors",
]
