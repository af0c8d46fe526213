# ViPR's PE as the paper has it (paper §3.3): the pose of t itself from the absolute inputs
# [p, q, Δp, Δq] of t-1, t, t+1, trained on the APR's and RPR's outputs of the training images
# (no remedy). The APR and RPR checkpoints come from the experiment or the pipeline.
trainer:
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
    batch_size: 32
    remedy: none
