# ViPR's PE as the paper has it (paper §3.3) on the quickstart data. Needs runs/quickstart/apr and rpr.
recipe: recipes/cpu/pe.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/pe
data:
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
