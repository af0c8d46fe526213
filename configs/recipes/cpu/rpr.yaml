# RPR (paper §3.2) on a CPU in minutes. The first epoch fills the flow cache (OpenCV DIS in the
# workers); later epochs read only cached zone features.
trainer:
  max_epochs: 30
model:
  class_path: vipr.stages.rpr.RPRModule
  init_args:
    # Wider than the paper-sized default (64, 16): its 16-unit dense layer cannot hold both the
    # rotation and the forward motion (benchmarks/README.md, "The quickstart RPR").
    hidden: 128
    fc_hidden: 64
    # β₂ = 1: displacements between frames are centimetres, so β₂ = 10 weights the rotation so
    # far above them that the forward motion stays at its mean (docs/training.md, "RPR").
    beta: 1.0
    learning_rate: 3.0e-3
    lr_scheduler: {class_path: vipr.stages.schedules.OneCycle}
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 32
