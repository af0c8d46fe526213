# Overlay: a quick smoke run of any stage (two batches per epoch, one epoch, no workers).
trainer:
  accelerator: cpu
  precision: 32-true
  max_epochs: 1
  check_val_every_n_epoch: 1
  limit_train_batches: 2
  limit_val_batches: 2
  limit_test_batches: 2
  num_sanity_val_steps: 0
  enable_progress_bar: false
dataset:
  num_workers: 0
data:
  init_args:
    batch_size: 2
