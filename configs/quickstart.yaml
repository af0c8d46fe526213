# The main job on the built-in synthetic data: vipr pipeline --config configs/quickstart.yaml
# Generates data/quickstart if missing, trains and tests every stage into runs/quickstart/<stage>,
# then writes runs/quickstart/report.md (the paper's Table 1), report.json, plots and TUM files.
name: quickstart
out: runs/quickstart
dataset: datasets/quickstart.yaml
preset: quickstart
stages: pipelines/quickstart.yaml
# Two stages at once where their threads fit in the machine's (vipr.orchestration.schedule).
jobs: 2
