# Three β₂ values on the quickstart RPR config: minutes on a CPU.
#   vipr sweep --config configs/sweeps/quickstart.yaml --launcher local --out runs/sweep-quickstart
configs: [../rpr_quickstart.yaml]
grid:
  model.init_args.beta: [1, 10, 100]
metric: val/displacement_median_m
mode: min
args: ["--trainer.max_epochs=5"]
