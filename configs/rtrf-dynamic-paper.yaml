# The reference's space-time RTRF (SynergyNeRF_4D, its D-NeRF lego config and config defaults):
# 48 channels per plane, 256-wide MLPs, density from the mixing MLP only, 4096-ray batches for 30000
# steps, 16^3 -> 200^3 voxels upsampled at steps 3000, 5000, ..., 15000, occupancy at 2000 and 4000
# (alpha 1e-3), the time axis 16 -> 24 vertices with its smoothness 2.5x, quadratic smoothness 0.005
# (lego's; 1e-4 is the reference's default), L1 1e-4, the curriculum 0.05 -> 0.95 (lego's).
# Deviation: this project's colour head has one hidden layer (the reference's app MLP two).
model:
  kind: rtrf-dynamic
  channels: 48
  mlp_width: 256
  color_width: 256
  density_planes: none
  curriculum_start: 0.05
  curriculum_end: 0.95
  time_cells_init: 16
  time_cells_final: 24
  time_smoothness_weight: 2.5
views:
  count: 25
  strategy: sequence
train:
  iters: 30000
  time_budget_s: 0         # the reference trains every step, however long that takes
  depth_weight: 0.0
  batch_rays: 4096
  lr_grid: 0.02
  lr_net: 0.001
  voxels_init: 4096        # 16^3
  voxels_final: 8000000    # 200^3
  upsample_at: [0.1, 0.16667, 0.23333, 0.3, 0.36667, 0.43333, 0.5]
  occupancy_at: [0.06667, 0.13333]
  occupancy_resolution: 200
  occupancy_threshold: 0.001
  distortion_weight: 0.0    # the reference has no distortion loss
  max_samples: 1024
  tv_weight: 0.005
  l1_weight: 0.0001
  l1_weight_late: 0.0001
  max_side: 800
video:
  paths: [timesweep, orbit]
mesh:
  time: 0.5
  colors: field
  refine: 0.0
