# ViPR's PE as the paper has it (paper §3.3) on the quickstart data: the pose of t itself from the
# absolute inputs [p, q, Δp, Δq] of t-1, t, t+1, trained on the APR's and RPR's outputs of the
# training images (no remedy). Needs runs/quickstart/apr and runs/quickstart/rpr.
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/pe
  max_epochs: 30
  log_every_n_steps: 5
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    # α₃, the weight the paper grid-searches (configs/sweeps/alpha3.yaml); 0.1 was chosen on the
    # validation split among 1, 0.3 and 0.1 for these inputs (docs/methods.md).
    alpha: 0.1
    beta: 1.0
    inputs: absolute
    residual: false
data:
  class_path: vipr.stages.pe_inputs.StageInputsDataModule
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
    batch_size: 32
    remedy: none
