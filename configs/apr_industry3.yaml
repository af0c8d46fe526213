# APR (paper §3.1, time-distributed PoseNet) with the paper's settings, for a GPU: 224² crops, α₁ = 1, β₁ = 30.
# Industry scenario #3 (paper §4.1): here the synthetic preset (`vipr synth --preset industry3 --out data/industry3`); point --data.root at your own recording (--data.format csv for the Industry CSV layout).
# ImageNet weights: --model.pretrained_backbone /path/to/googlenet-1378be20.pth (a local file; never downloaded).
trainer:
  default_root_dir: runs/industry3/apr
  max_epochs: 300
  precision: 16-mixed
model:
  class_path: vipr.stages.apr.APRModule
  init_args:
    alpha: 1.0
    beta: 30.0
    learning_rate: 1.0e-4
    backbone_learning_rate: 1.0e-5
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/industry3
    format: 7scenes
    short_side: 256
    crop: 224
    batch_size: 32
    num_workers: 8
