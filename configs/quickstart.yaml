# The main job on the built-in synthetic data: vipr pipeline --config configs/quickstart.yaml
# Generates data/quickstart if missing, trains and tests every stage into runs/quickstart/<stage>,
# then writes runs/quickstart/report.md (the paper's Table 1), report.json, plots and TUM files.
name: quickstart
out: runs/quickstart
data:
  root: data/quickstart
  preset: quickstart
  seed: 0
stages:
  apr: [configs/apr_quickstart.yaml]
  rpr: [configs/rpr_quickstart.yaml]
  pe: [configs/pe_quickstart.yaml]
  # The PE trained without the remedy against copying the APR (for the comparison in the report).
  pe_no_remedy: [configs/pe_quickstart.yaml]
  posenet: [configs/posenet_quickstart.yaml]
  apr_lstm: [configs/apr_lstm_quickstart.yaml]
  e2e: [configs/e2e_quickstart.yaml]
  # A classical baseline none of the paper's methods has: an EKF fusing the tested APR and RPR runs.
  fusion_ekf: []
arguments:
  pe_no_remedy: [--model.init_args.remedy, none]
