# The default preset for data that carries times (D-NeRF, a nerfstudio transforms.json with "time"):
# the space-time RTRF field (HexPlane's six planes multiplied within a pair and concatenated across
# pairs, the coordinate MLP on [f, t, xn], t also to the colour head, the channel-wise curriculum,
# which the plan leaves out of this preset's 3000 steps: train.curriculum auto, `always` keeps it),
# with the static default's CPU engineering (configs/rtrf.yaml): 16 channels instead of 48, 64-wide
# MLPs instead of 256, the plane features' sum added to the density, 2048-ray batches, a 32^3 ->
# 128^3 grid; two occupancy updates (below). The reference's values are configs/rtrf-dynamic-paper.yaml;
# the effect of each deviation on dynamic data is to be measured in BENCHMARKS.md.
# Kept from the reference: the time axis 16 -> 24 vertices over the upsample steps (below the 25
# training frames of the D-NeRF sparse protocol), the time-axis smoothness weighted 2.5x, L1 1e-4.
model:
  kind: rtrf-dynamic
  channels: 16
  mlp_width: 64
  color_width: 64
  density_planes: shared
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
  occupancy_at: [0.06667, 0.13333]   # two updates (the reference's), not five: each takes the maximum
                                     # over the 16-24 time vertices, as many field evaluations per cell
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
