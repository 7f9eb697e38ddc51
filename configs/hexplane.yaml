# Baseline `hexplane`: HexPlane's field (the tensorf-vm field on HexPlane's six space-time planes:
# density factors summed into the density, appearance factors through a linear basis into a small
# shading MLP; no coordinate input, no curriculum, no time input to the MLP) with the dynamic
# default's CPU schedule (rtrf-dynamic.yaml), so that presets compare at equal budget. HexPlane's
# D-NeRF sizes: 24 appearance and 8 density channels, 128-wide shading MLP.
model:
  kind: hexplane
  channels: 24
  density_channels: 8
  color_width: 128
  curriculum_start: 0.0
  curriculum_end: 0.0
  time_cells_init: 16
  time_cells_final: 24
  time_smoothness_weight: 2.5
views:
  count: 25
  strategy: sequence
train:
  iters: 3000
  time_budget_s: 900
  batch_rays: 2048
  voxels_final: 2097152    # 128^3
  occupancy_at: [0.06667, 0.13333]   # two updates (the reference's), not five: each takes the maximum
                                     # over the 16-24 time vertices, as many field evaluations per cell
  occupancy_resolution: 64       # not the static 96: each cell is judged at every time vertex
  occupancy_threshold: 0.001
  distortion_weight: 0.0    # as the dynamic presets' figures were measured (BENCHMARKS.md)
  l1_weight: 0.0001
  l1_weight_late: 0.0001
video:
  paths: [timesweep, orbit]
mesh:
  time: 0.5
  colors: field
  refine: 0.0
