# The online PE (the project's, docs/design.md §1) on the quickstart data. Needs runs/quickstart/apr and rpr.
recipe: recipes/cpu/pe_online.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/pe_online
data:
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
