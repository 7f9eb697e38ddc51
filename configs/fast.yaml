# A small, quick run for tests and smoke runs: low resolution, few steps.
ingest:
  max_side: 800
poses:
  max_image_size: 800
model:
  channels: 8
  mlp_width: 32
  color_width: 32
train:
  iters: 200
  batch_rays: 1024
  max_side: 120
  voxels_init: 13824     # 24^3
  voxels_final: 262144   # 64^3
  occupancy_resolution: 64
  log_every: 20
  eval_every: 100
  checkpoint_every: 50
  eval_max_side: 60
  eval_views: 2
mesh:
  resolution: 64
video:
  frames: 60
  max_side: 96
