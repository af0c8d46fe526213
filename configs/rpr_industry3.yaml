# RPR (paper §3.2) with the paper's settings, for a GPU: FlowNet2-S on 224² centre crops.
# Weights: --data.flow.weights /path/to/FlowNet2-S_checkpoint.pth.tar (a local file; never
# downloaded). Without weights, set --data.flow.backend dis (OpenCV, CPU workers).
trainer:
  default_root_dir: runs/industry3/rpr
  max_epochs: 300
model:
  class_path: vipr.stages.rpr.RPRModule
  init_args:
    alpha: 1.0
    beta: 10.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/industry3
    image_frames: []
    short_side: 256
    crop: 224
    batch_size: 100
    num_workers: 8
    flow:
      backend: flownet2s
      weights: FlowNet2-S_checkpoint.pth.tar
      short_side: 256
      crop: 224
