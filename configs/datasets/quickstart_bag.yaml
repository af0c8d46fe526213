# The quickstart recorded as ROS 2 bags (vipr synth --preset quickstart --format rosbag --out
# data/quickstart_bag): data/quickstart_bag/rosbag.yaml names the image and pose topics and the
# splits; the frames are read from the bags once and then from data/quickstart_bag/.vipr-cache/bags.
# The rest is configs/datasets/quickstart.yaml's.
root: data/quickstart_bag
format: rosbag
short_side: 48
crop: null
flow:
  backend: dis
  options: {preset: medium}
num_workers: 2
