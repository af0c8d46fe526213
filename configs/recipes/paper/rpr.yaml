# RPR (paper §3.2) with the paper's settings (FlowNet2-S on 224² crops from the dataset section,
# batch 100), for a GPU.
trainer:
  max_epochs: 300
model:
  class_path: vipr.stages.rpr.RPRModule
  init_args:
    alpha: 1.0
    beta: 10.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 100
