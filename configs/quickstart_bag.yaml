# The quickstart from ROS 2 bags: vipr pipeline --config configs/quickstart_bag.yaml
# Generates data/quickstart_bag (the quickstart's frames and poses as MCAP bags) if missing, then
# runs the quickstart's stages on it into runs/quickstart_bag.
name: quickstart_bag
out: runs/quickstart_bag
dataset: datasets/quickstart_bag.yaml
preset: quickstart
stages: pipelines/quickstart.yaml
