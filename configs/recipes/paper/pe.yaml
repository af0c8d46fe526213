# PE (paper §3.3) with the paper's settings: the pose itself from the absolute inputs of t-1, t,
# t+1, trained on the APR's own training predictions (no remedy). configs/pipelines/paper.yaml
# trains the project's PE (residual output, augmented remedy) beside it as `pe_project`.
trainer:
  max_epochs: 300
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    alpha: 1.0
    beta: 1.0
    residual: false
data:
  class_path: vipr.stages.pe_inputs.StageInputsDataModule
  init_args:
    batch_size: 100
    remedy: none
