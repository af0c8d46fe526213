# The online PE (the project's, docs/methods.md) on Industry scenario #3: needs runs/industry3/apr and rpr.
recipe: recipes/paper/pe_online.yaml
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/pe_online
data:
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
