# RPR (paper §3.2) on the quickstart data, on a CPU in minutes.
recipe: recipes/cpu/rpr.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/rpr
