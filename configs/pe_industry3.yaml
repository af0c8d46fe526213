# PE (paper §3.3) on Industry scenario #3: needs runs/industry3/apr and runs/industry3/rpr.
recipe: recipes/paper/pe.yaml
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/pe
data:
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
