# The PoseNet baseline (Table 1) on Industry scenario #3 with the paper's settings, for a GPU.
recipe: recipes/paper/posenet.yaml
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/posenet
