# PE (paper §3.3) on a 7-Scenes scene: needs runs/7scenes/apr and runs/7scenes/rpr.
dataset: datasets/7scenes.yaml
trainer:
  default_root_dir: runs/7scenes/pe
  max_epochs: 300
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    alpha: 1.0
    beta: 1.0
    # The paper's PE: the pose itself from the absolute inputs of t-1, t, t+1, trained on the
    # APR's own training predictions (no remedy).
    residual: false
data:
  class_path: vipr.stages.pe_inputs.StageInputsDataModule
  init_args:
    apr_checkpoint: runs/7scenes/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/7scenes/rpr/checkpoints/last.ckpt
    batch_size: 100
    remedy: none
