# Baseline `rtrf-no-curriculum`: the default preset (rtrf.yaml) with every plane channel on from the
# first step (curriculum start == end switches the curriculum off: its weights are all ones).
model:
  channels: 16
  mlp_width: 64
  color_width: 64
  curriculum_start: 0.0
  curriculum_end: 0.0
train:
  iters: 1000
  batch_rays: 2048
