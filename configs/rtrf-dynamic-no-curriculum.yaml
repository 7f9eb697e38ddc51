# Ablation `rtrf-dynamic-no-curriculum`: the dynamic default (rtrf-dynamic.yaml) with the channel-wise
# curriculum off, at the same budget.
model:
  kind: rtrf-dynamic
  channels: 16
  mlp_width: 64
  color_width: 64
  density_planes: shared
  curriculum_start: 0.0   # the ablation: all plane channels on from the first step
  curriculum_end: 0.0
  time_cells_init: 16
  time_cells_final: 24
  time_smoothness_weight: 2.5
views:
  count: 25                # the D-NeRF sparse protocol: 25 training frames ...
  strategy: sequence       # ... evenly spaced through the training split, first and last included
train:
  iters: 3000
  time_budget_s: 900
  batch_rays: 2048
  voxels_final: 2097152    # 128^3
  occupancy_at: [0.06667, 0.13333]
  occupancy_resolution: 64       # not the static 96: each cell is judged at every time vertex
  occupancy_threshold: 0.001
  distortion_weight: 0.0    # as the dynamic presets' figures were measured (BENCHMARKS.md)
  l1_weight: 0.0001        # the reference's L1 on the density planes
  l1_weight_late: 0.0001
video:
  paths: [timesweep, orbit]   # fixed camera through time 0 -> 1; an orbit with time advancing
mesh:
  time: 0.5                # the capture time the mesh shows
  colors: field            # the photos show the scene at other times: colours from the field ...
  refine: 0.0              # ... and no refinement against them
