# PE (paper §3.3) on Industry scenario #3: needs runs/industry3/apr and runs/industry3/rpr.
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/pe
  max_epochs: 300
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    alpha: 1.0
    beta: 1.0
    # The paper's PE: the pose itself from the absolute inputs of t-1, t, t+1, trained on the
    # APR's own training predictions (no remedy). configs/pipelines/industry3.yaml trains the
    # project's PE (residual output, augmented remedy) beside it as `pe_project`.
    residual: false
data:
  class_path: vipr.stages.pe_inputs.StageInputsDataModule
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
    batch_size: 100
    remedy: none
