# Baseline `coord-mlp`: the default preset (rtrf.yaml) with the planes off, so the mixing MLP sees
# the raw normalised coordinate only. The paper's argument for the planes is checked against it.
model:
  channels: 16
  mlp_width: 64
  color_width: 64
  use_planes: false
train:
  iters: 1000
  batch_rays: 2048
