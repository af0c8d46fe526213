# Grid search over α₃, the PE's position weight (paper §3.3), on the paper's PE (configs/pe_quickstart.yaml).
#   vipr sweep --config configs/sweeps/alpha3.yaml --launcher local --out runs/sweep-alpha3
#   vipr sweep --report runs/sweep-alpha3
# The PE reads the APR and RPR checkpoints that pe_quickstart.yaml names: train those first.
configs: [../pe_quickstart.yaml]
grid:
  model.init_args.alpha: [0.1, 0.3, 1, 3, 10]
metric: val/position_median_m
mode: min
test: true
slurm: ["--time=02:00:00", "--cpus-per-task=4"]
