# Defaults of every `vipr fit|validate|test|predict`, applied before the --config files.
# A stage config holds only what differs from these.
seed_everything: 0
trainer:
  # The run folder: config.yaml, checkpoints/last.ckpt, metrics.json, predictions/ (DESIGN.md §5).
  default_root_dir: runs/default
  log_every_n_steps: 10
  max_epochs: 10
checkpoint:
  save_last: true
  save_top_k: 0
