# `rtrf-pipeline demo`: the default preset (1000 steps), trained and rendered at 200 pixels, with
# a 60-frame turntable and a 160^3 mesh, so that the whole chain (capture, structure from motion,
# training, evaluation, mesh, videos, report) ends within 15 minutes on 2 CPU cores (BENCHMARKS.md).
train:
  max_side: 200
video:
  frames: 60
mesh:
  resolution: 160
