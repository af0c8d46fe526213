# Every stage on Industry scenario #1 with the paper's settings, for a GPU: vipr pipeline --config configs/industry1.yaml
# The paper's stage recipes (the paper trains every scenario alike); the report has a row
# per test run (one per challenge of paper §4.1), a row per camera and the ∅ total.
name: industry1
out: runs/industry1
dataset: datasets/industry1.yaml
preset: industry1
stages: pipelines/paper.yaml
