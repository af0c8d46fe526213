# APR (paper §3.1) on the quickstart data, on a CPU in minutes: vipr fit --config configs/apr_quickstart.yaml
# (the recipe recipes/cpu/apr.yaml on the dataset datasets/quickstart.yaml).
recipe: recipes/cpu/apr.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/apr
