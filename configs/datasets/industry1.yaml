# Industry scenario #1 (vipr synth --preset industry1 --out data/industry1, or your recording in the
# 7-Scenes layout): the paper's 224² centre crops, FlowNet2-S flow on the same crops.
root: data/industry1
short_side: 256
crop: 224
flow:
  backend: flownet2s
  weights: FlowNet2-S_checkpoint.pth.tar
  short_side: 256
  crop: 224
num_workers: 8
