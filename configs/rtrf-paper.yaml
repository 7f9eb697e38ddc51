# The reference schedule of method.md (SynergyNeRF, lego): C = 48, 256-wide MLPs, 30k steps of
# 4096 rays, 48^3 -> 200^3 grid with upsamples at 3500..15000, occupancy updates at 2000 and 4000.
model:
  channels: 48
  mlp_width: 256
  color_width: 256
  curriculum_start: 0.1
  curriculum_end: 0.5
  feature_frequencies: 2   # the reference's colour head also sees PE_2 of [SH(d), features]
  density_planes: none     # the reference's density comes from the mixing MLP only
train:
  iters: 30000
  time_budget_s: 0         # the reference trains every step, however long that takes
  depth_weight: 0.0        # the reference has no depth loss on the sparse points
  batch_rays: 4096
  lr_grid: 0.02
  lr_net: 0.001
  voxels_init: 110592     # 48^3
  voxels_final: 8000000   # 200^3
  upsample_at: [0.11667, 0.16667, 0.23333, 0.3, 0.36667, 0.43333, 0.5]
  occupancy_at: [0.06667, 0.13333]
  occupancy_resolution: 200
  occupancy_threshold: 0.0001
  distortion_weight: 0.0    # the reference has no distortion loss
  step_ratio: 0.5
  max_samples: 1024        # no cap in practice: 0.5 voxel at 200^3 is about 692 samples per diagonal
  tv_weight: 0.0009
  l1_weight: 0.00008
  l1_weight_late: 0.00004
  max_side: 800
