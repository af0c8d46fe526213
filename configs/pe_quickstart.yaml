# PE (paper §3.3) on the quickstart data: fuses the APR's and RPR's predictions. Needs the two
# stage runs: vipr fit --config configs/apr_quickstart.yaml and configs/rpr_quickstart.yaml.
# Their predictions are computed once (cached under data/quickstart/.vipr-cache/pe-inputs/);
# this stage's own data section loads no images and no flow.
trainer:
  default_root_dir: runs/quickstart/pe
  accelerator: cpu
  max_epochs: 60
  log_every_n_steps: 5
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    apr_checkpoint: runs/quickstart/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/quickstart/rpr/checkpoints/last.ckpt
    # α₃ = 0.1, chosen on the validation split among 1, 0.3 and 0.1 (README, PE section).
    alpha: 0.1
    beta: 1.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/quickstart
    image_frames: []
    short_side: null
    crop: 64
    batch_size: 32
    num_workers: 0
