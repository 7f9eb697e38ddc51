# The default preset: RTRF engineered for time-to-quality on a CPU (see BENCHMARKS.md).
# Every key is a field of pipeline/config.py; unknown keys are errors.
model:
  channels: 16
  mlp_width: 64
  color_width: 64
train:
  iters: 1500
  batch_rays: 2048
  voxels_init: 32768     # 32^3
  voxels_final: 2097152  # 128^3
