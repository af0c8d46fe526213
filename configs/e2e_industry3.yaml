# E2E variant (paper §6) with scenario #3 settings: 224² crops as apr_industry3.yaml, FlowNet2-S
# as rpr_industry3.yaml (--data.init_args.flow.weights /path/to/FlowNet2-S_checkpoint.pth.tar).
trainer:
  default_root_dir: runs/industry3/e2e
  max_epochs: 50
  precision: 16-mixed
model:
  class_path: vipr.stages.e2e.E2EModule
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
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
    flow:
      backend: flownet2s
      weights: FlowNet2-S_checkpoint.pth.tar
      short_side: 256
      crop: 224
