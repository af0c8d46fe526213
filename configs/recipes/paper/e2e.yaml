# The end-to-end ViPR variant (paper §6) with the paper's settings, fine-tuned from the APR and
# RPR checkpoints (which the experiment or the pipeline gives).
trainer:
  max_epochs: 50
  precision: 16-mixed
model:
  class_path: vipr.stages.e2e.E2EModule
  init_args:
    learning_rate: 1.0e-4
    backbone_learning_rate: 1.0e-5
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 32
