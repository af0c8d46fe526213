# The end-to-end ViPR variant (paper §6) on Industry scenario #3, fine-tuned from the stage runs.
recipe: recipes/paper/e2e.yaml
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/e2e
model:
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
