# Baseline `coord-mlp`: the default preset (the typed config's defaults, configs/rtrf.yaml) with the
# planes off, so the mixing MLP sees the raw normalised coordinate only. The paper's argument for the
# planes is checked against it.
model:
  use_planes: false
