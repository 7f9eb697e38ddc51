# Issue 18's panel: is the default at least as good as every baseline at equal time, on every scene?
#
#   rtrf-pipeline bench --panel benchmarks/panel_issue18.yaml \
#       --presets rtrf,tensorf-vm,rtrf-no-curriculum,coord-mlp --budget 5,20 --out /tmp/panel18
#
# Relative inputs are read from this file's folder (benchmarks/): ../../shared is the shared/ beside
# the checkout, ../rtrf-demo the folder `rtrf-pipeline demo` (scripts/demo.sh) writes at the repo root.
# rings and bowl are scenes rendered for this check and not tuned on; their paths are this machine's
# (render them with `python -m examples.fresh_scenes /work/bq/fresh/rings --scene rings`, and bowl).
scenes:
  # issue 4's views and test views (every 8th of the 200); the curve's views at 200 px (BENCHMARKS.md)
  - name: lego-8
    input: ../../shared/data/nerf_synthetic_lego_400
    views: 8
    view_indices: [26, 86, 2, 55, 75, 93, 16, 73]
    set: [evaluate.every=8, train.eval_max_side=200]
  # the demo's capture and views, trained and evaluated at 200 px on every 2nd held-out view (BENCHMARKS.md)
  - name: demo
    input: ../rtrf-demo/capture/images
    views: 10
    set: [train.max_side=200, evaluate.every=2]
  # the phone capture: structure from motion on all 50 photos, 10 to train, 40 held out
  - name: fox
    input: ../../shared/data/instant_ngp_fox/images
    views: 10
  # thin structures in large empty space, sparse views
  - name: rings
    input: /work/bq/fresh/rings
    views: 4
  - name: bowl
    input: /work/bq/fresh/bowl
    views: 8
