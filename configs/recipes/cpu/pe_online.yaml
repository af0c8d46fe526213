# The online PE (the project's, not the paper's: docs/design.md §1): the EKF over each frame's
# APR pose and RPR step with its noise set by a GRU, causal, with a covariance per pose.
trainer:
  max_epochs: 4
  log_every_n_steps: 2
  # Every epoch: the covariance is calibrated on the validation streams at each validation.
  check_val_every_n_epoch: 1
model:
  class_path: vipr.stages.online_pe.OnlinePEModule
  init_args:
    # The pose of frame t once frame t+1 has arrived (0: as frame t arrives).
    lookahead: 1
    # Above the module's 3e-4: in 32 steps the head's last layer, which starts at zero, has to
    # move far enough to change the filter's noise.
    learning_rate: 1.0e-3
data:
  class_path: vipr.stages.pe_tracks.TrackDataModule
  init_args:
    # Every training stretch's APR poses are the truth plus errors drawn from the APR's error
    # model measured on the held-out frames (data.synthetic_fraction 1), so no augmented views
    # of the training images are needed; their RPR steps get a mean error of their own, as on a
    # new path.
    remedy: none
    batch_size: 16
    stretch: 96
    stretches_per_epoch: 128
