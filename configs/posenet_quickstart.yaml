# PoseNet baseline (single frame t; the paper's Table 1) on the quickstart data, on a CPU.
trainer:
  default_root_dir: runs/quickstart/posenet
  accelerator: cpu
  max_epochs: 10
  # Validation (and the batch-norm re-estimate before it) every second epoch, to save CPU time.
  check_val_every_n_epoch: 2
model:
  class_path: vipr.stages.apr.APRModule
  init_args:
    frames: 1
    learning_rate: 3.0e-4
    # β₁ = 3, not the paper's 30: on this short CPU schedule (about 370 steps) β₁ = 30 let the
    # orientation term dominate and the position stayed near the mean (training error 3.6 m
    # after 150 steps with β₁ = 30 at lr 1e-3, 2.4 m with β₁ = 3 at lr 3e-4).
    beta: 3.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/quickstart
    image_frames: [1]
    short_side: 72
    crop: 64
    batch_size: 16
    num_workers: 2
