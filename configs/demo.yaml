# `rtrf-pipeline demo`: the default preset, trained and rendered at 200 pixels so that the whole
# chain (capture, structure from motion, training, evaluation, mesh, videos) ends in about
# 10 minutes on 2 CPU cores.
train:
  max_side: 200
video:
  frames: 72
mesh:
  resolution: 192
