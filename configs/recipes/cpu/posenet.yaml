# The PoseNet baseline (Table 1: the APR on frame t alone) with the CPU APR recipe.
recipe: apr.yaml
model:
  init_args:
    frames: 1
