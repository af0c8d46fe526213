# APR (paper §3.1) with the paper's settings (224² crops from the dataset section, batch 32,
# mixed precision), for a GPU.
trainer:
  max_epochs: 300
  precision: 16-mixed
model:
  class_path: vipr.stages.apr.APRModule
  init_args:
    alpha: 1.0
    beta: 30.0
    learning_rate: 1.0e-4
    # torchvision's ImageNet GoogLeNet, by name (downloaded once into the torch hub cache under
    # TORCH_HOME; or a local path). PoseNet (Kendall et al.) also started from pretrained weights.
    pretrained_backbone: imagenet
    backbone_learning_rate: 1.0e-5
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    batch_size: 32
