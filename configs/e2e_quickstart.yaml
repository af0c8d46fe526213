# The end-to-end ViPR variant (paper §6) on the quickstart data, fine-tuned from runs/quickstart/apr and rpr.
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/e2e
  max_epochs: 1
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
    batch_size: 16
