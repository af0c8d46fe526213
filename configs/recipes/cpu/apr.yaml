# APR (paper §3.1) on a CPU in minutes, at the quickstart's sizes (no dataset: an experiment or a
# pipeline names it).
trainer:
  max_epochs: 10
  check_val_every_n_epoch: 5
model:
  class_path: vipr.stages.apr.APRModule
  init_args:
    # The CPU recipe (benchmarks/README.md, "The quickstart APR"): a ResNet-18 learns the map
    # where GoogLeNet, trained from scratch on a few hundred steps, stays near the mean.
    backbone: resnet18
    # Each image standardised by its own statistics: a test recording under other light then
    # looks like the training ones (with the lighting augmentation below).
    normalization: image
    dropout: 0.1
    learning_rate: 1.0e-3
    # β₁ = 3, not the paper's 30: on a schedule of a few hundred steps β₁ = 30 lets the
    # orientation term dominate and the position stays near the mean (docs/training.md, "APR").
    beta: 3.0
    # Warm-up, then a cosine decay to nearly zero, per step.
    lr_scheduler: {class_path: vipr.stages.schedules.OneCycle}
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 32
    lighting: true
