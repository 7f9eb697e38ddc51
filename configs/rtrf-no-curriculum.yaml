# Baseline `rtrf-no-curriculum`: the default preset (the typed config's defaults, configs/rtrf.yaml)
# with every plane channel on from the first step (curriculum start == end switches the curriculum
# off: its weights are all ones), whatever train.curriculum says. On runs under 30000 steps the
# default's plan leaves the curriculum out too (pipeline/stages/needs.py); measure the curriculum
# itself with `--set train.curriculum=always` against this preset.
model:
  curriculum_start: 0.0
  curriculum_end: 0.0
