# The vote PE (the project's, not the paper's: docs/design.md §1): APR votes carried along the RPR
# over 31 frames around t, so it looks 17 frames ahead (2 + 31 // 2).
trainer:
  max_epochs: 30
  log_every_n_steps: 5
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    # α₃ = 0.1, chosen on the validation split among 1, 0.3 and 0.1 (docs/methods.md).
    alpha: 0.1
    beta: 1.0
    # Votes relative to the APR over 31 frames (about 9 s at 3.5 Hz), not the paper's absolute
    # poses of t-1, t, t+1: the APR's error changes slowly along a path, so three frames cannot
    # average it out, and absolute inputs let the PE learn corrections tied to places of the
    # training map (docs/methods.md, "The vote PE").
    inputs: relative
    context: 31
data:
  class_path: vipr.stages.pe_inputs.StageInputsDataModule
  init_args:
    batch_size: 32
