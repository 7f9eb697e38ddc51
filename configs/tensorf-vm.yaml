# Baseline `tensorf-vm`: TensoRF's own VM field (separate density factors summed into the density,
# no MLP; appearance factors through a linear basis into a small shading MLP) in this project's
# modules, with the default preset's CPU schedule (rtrf.yaml) so that presets compare at equal
# budget. TensoRF's lego sizes: 16 density and 48 appearance channels per factor, 128-wide shading
# MLP. Deviations from TensoRF's code: the shading MLP also sees SH(d), as RTRF's colour head does,
# and one TV weight covers both grids.
model:
  kind: tensorf-vm
  channels: 48
  density_channels: 16
  color_width: 128
  curriculum_start: 0.0
  curriculum_end: 0.0
