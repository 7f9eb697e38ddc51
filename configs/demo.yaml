# `rtrf-pipeline demo`: the default preset with 1000 steps on a 96^3 final grid instead of 5000 on
# 128^3, trained and rendered at 200 pixels, with a 60-frame turntable and a 160^3 mesh, so that the
# whole chain (capture, structure from motion, training, evaluation, mesh, videos, report) ends
# within 15 minutes on 2 CPU cores (BENCHMARKS.md).
train:
  iters: 1000
  voxels_final: 884736   # 96^3
  max_side: 200
  eval_every: 250        # four points on the report's error-against-time curve
video:
  frames: 60
  max_side: 200          # as the demo's figures were measured (the default is 400)
mesh:
  resolution: 160
