# Baseline `rtrf-no-curriculum`: the default preset (the typed config's defaults, configs/rtrf.yaml)
# with every plane channel on from the first step (curriculum start == end switches the curriculum
# off: its weights are all ones).
model:
  curriculum_start: 0.0
  curriculum_end: 0.0
