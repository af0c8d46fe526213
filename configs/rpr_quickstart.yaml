# RPR (paper §3.2) on the quickstart data, on a CPU in minutes. The first epoch fills the flow
# cache (OpenCV DIS in the workers); later epochs read only cached zone features.
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/rpr
  max_epochs: 15
model:
  class_path: vipr.stages.rpr.RPRModule
  init_args:
    beta: 10.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 32
