# The end-to-end ViPR variant (paper §6) on the quickstart data, fine-tuned from runs/quickstart/apr and rpr.
recipe: recipes/cpu/e2e.yaml
dataset: datasets/quickstart.yaml
trainer:
  default_root_dir: runs/quickstart/e2e
model:
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
