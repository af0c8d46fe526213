# The online PE (the project's, docs/methods.md) on Industry scenario #3: needs runs/industry3/apr
# and runs/industry3/rpr. The quickstart recipe with the scenario's run folders.
dataset: datasets/industry3.yaml
trainer:
  default_root_dir: runs/industry3/pe_online
  max_epochs: 4
  check_val_every_n_epoch: 1
model:
  class_path: vipr.stages.online_pe.OnlinePEModule
  init_args:
    lookahead: 1
data:
  class_path: vipr.stages.pe_tracks.TrackDataModule
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
    remedy: none
    batch_size: 16
    stretch: 96
    stretches_per_epoch: 128
