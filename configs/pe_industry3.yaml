# PE (paper §3.3) with the paper's scenario #3 settings (Industry dataset, here the synthetic
# industry3 preset: `vipr synth --preset industry3 --out data/industry3`). Needs the APR and RPR
# runs of this family: vipr fit --config configs/apr_industry3.yaml and configs/rpr_industry3.yaml
# (then this stage computes their predictions once and trains on them).
trainer:
  default_root_dir: runs/industry3/pe
  max_epochs: 300
model:
  class_path: vipr.stages.pe.PEModule
  init_args:
    apr_checkpoint: runs/industry3/apr/checkpoints/last.ckpt
    rpr_checkpoint: runs/industry3/rpr/checkpoints/last.ckpt
    alpha: 1.0
    beta: 1.0
data:
  class_path: vipr.data.datamodule.PoseDataModule
  init_args:
    root: data/industry3
    format: 7scenes
    image_frames: []
    short_side: null
    crop: 224
    batch_size: 100
    num_workers: 2
