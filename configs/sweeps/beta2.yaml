# Grid search over β₂, the RPR's rotation weight (paper eq. 4), on the quickstart RPR config.
#   vipr sweep --config configs/sweeps/beta2.yaml --launcher local --out runs/sweep-beta2
#   vipr sweep --config configs/sweeps/beta2.yaml --launcher slurm --out runs/sweep-beta2 --submit
#   vipr sweep --report runs/sweep-beta2
# For your own data, add your configs after the base one (they compose left to right).
configs: [../rpr_quickstart.yaml]
grid:
  model.init_args.beta: [1, 3, 10, 30, 100, 300]
metric: val/displacement_median_m
mode: min
test: true
slurm: ["--time=02:00:00", "--cpus-per-task=4"]
