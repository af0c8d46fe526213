# Every stage on Industry scenario #3 with the paper's settings, for a GPU: vipr pipeline --config configs/industry3.yaml
name: industry3
out: runs/industry3
dataset: datasets/industry3.yaml
preset: industry3
stages: pipelines/paper.yaml
