# RPR (paper §3.2) on Industry scenario #3 with the paper's settings, for a GPU.
recipe: recipes/paper/rpr.yaml
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/rpr
