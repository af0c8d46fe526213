# APR+LSTM baseline (an LSTM over the three frames' features; the paper's Table 1), quickstart data, CPU.
trainer:
  default_root_dir: runs/quickstart/apr_lstm
  accelerator: cpu
  max_epochs: 8
model:
  class_path: vipr.models.apr.APRModule
  init_args:
    temporal: lstm
    learning_rate: 3.0e-4
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/quickstart
    short_side: 72
    crop: 64
    batch_size: 16
    num_workers: 2
