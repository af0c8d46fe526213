# PE (paper §3.3) on the quickstart data: needs runs/quickstart/apr and runs/quickstart/rpr.
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/pe
  max_epochs: 60
  log_every_n_steps: 5
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    # α₃ = 0.1, chosen on the validation split among 1, 0.3 and 0.1 (README, PE section).
    alpha: 0.1
    beta: 1.0
data:
  class_path: vipr.data.stage_inputs.StageInputsDataModule
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
    batch_size: 32
