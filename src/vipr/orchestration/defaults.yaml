# Defaults of every `vipr fit|validate|test|predict`, applied before the --config files.
# A stage config holds only what differs from these.
seed_everything: 0
trainer:
  # The run folder: config.yaml, checkpoints/last.ckpt, metrics.json, predictions/ (docs/design.md).
  default_root_dir: runs/default
  log_every_n_steps: 10
  max_epochs: 10
# vipr.callbacks.ResumeCheckpoint: checkpoints/last.ckpt at every epoch end, after
# interval_minutes of training within an epoch, and on SIGTERM or Ctrl-C.
checkpoint:
  interval_minutes: 15
