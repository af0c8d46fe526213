# The PoseNet baseline (Table 1: the APR on frame t alone) on the quickstart data, with the CPU APR recipe.
recipe: recipes/cpu/posenet.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/posenet
