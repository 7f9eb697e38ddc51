# The default preset ("rtrf"): the RTRF method (coordinate MLP on raw xyz + concatenated VM planes
# + channel-wise curriculum, which the plan keeps on runs of 30000 steps or more and leaves out of
# this preset's 15000: train.curriculum auto; at 4 training views or fewer the plan also leaves the
# MLP's o0 out of the density: train.sparse_views) engineered for time-to-quality on a CPU. The values are the defaults
# of the typed config (pipeline/config.py, rtrf/fields/config.py, rtrf/trainer.py); the deviations from
# the reference (configs/rtrf-paper.yaml) and their measured effect are in BENCHMARKS.md:
# 16 channels instead of 48, 64-wide MLPs instead of 256, the plane features' sum added to the
# density (TensoRF's VM density beside the MLP's), 2048-ray batches, 15000 steps or 18 minutes of training
# (whichever comes first), sooner where the whole command would exceed 15 minutes (train.command_budget_s:
# on 2 CPU cores the fox's default command trains for about 8.5 minutes), 32^3 -> 128^3 grid,
# sampling capped at 160 samples across the box diagonal, eight occupancy updates through the run at
# alpha 1e-2 on a grid of 96 cells along the box's longest side instead of two at 1e-4, early ray termination in training (1e-2), mip-NeRF 360's distortion loss (0.05, unmasked images only), and masked scenes trained over a random background colour per
# ray (train.random_background, a TrainStageConfig default).
model:
  channels: 16
  mlp_width: 64
  color_width: 64
  density_planes: shared
train:
  iters: 15000
  time_budget_s: 1080
  batch_rays: 2048
  voxels_final: 2097152   # 128^3
