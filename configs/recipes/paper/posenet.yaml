# The PoseNet baseline (Table 1: the APR on frame t alone) with the paper's APR settings.
recipe: apr.yaml
model:
  init_args:
    frames: 1
