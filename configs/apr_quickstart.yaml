# APR (paper §3.1) on the quickstart data (`vipr synth --preset quickstart --out data/quickstart`),
# on a CPU in minutes: small crops, few epochs. Run: vipr fit --config configs/apr_quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/apr
  accelerator: cpu
  max_epochs: 8
model:
  class_path: vipr.models.apr.APRModule
  init_args:
    learning_rate: 3.0e-4
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/quickstart
    short_side: 72
    crop: 64
    batch_size: 16
    num_workers: 2
