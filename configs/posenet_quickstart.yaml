# The PoseNet baseline (Table 1: the APR on frame t alone) with the quickstart APR recipe.
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/posenet
  max_epochs: 10
  # Validation (and the batch-norm re-estimate before it) every second epoch, to save CPU time.
  check_val_every_n_epoch: 2
model:
  class_path: vipr.stages.apr.APRModule
  init_args:
    frames: 1
    learning_rate: 3.0e-4
    # β₁ = 3, not the paper's 30: on a schedule of a few hundred steps β₁ = 30 lets the
    # orientation term dominate and the position stays near the mean (README, "Training a stage").
    beta: 3.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 16
