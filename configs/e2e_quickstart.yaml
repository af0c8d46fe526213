# E2E variant (paper §6, "Influence of RPR") on the quickstart data: the APR encoder output and
# the RPR LSTM output concatenated, initialised from the two stage checkpoints and fine-tuned
# end to end. The data section prepares frames as both stages did (images as
# apr_quickstart.yaml, flow as rpr_quickstart.yaml; a mismatch is refused).
trainer:
  default_root_dir: runs/quickstart/e2e
  accelerator: cpu
  max_epochs: 2
model:
  class_path: vipr.stages.e2e.E2EModule
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
    learning_rate: 1.0e-4
    backbone_learning_rate: 1.0e-5
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/quickstart
    short_side: 72
    crop: 64
    batch_size: 16
    num_workers: 2
    flow:
      backend: dis
      options: {preset: medium}
