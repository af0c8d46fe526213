# Industry scenario #3 (vipr synth --preset industry3 --out data/industry3, or your recording in the
# 7-Scenes layout): the paper's 224² centre crops, FlowNet2-S flow on the same crops.
root: data/industry3
short_side: 256
crop: 224
flow:
  backend: flownet2s
  weights: FlowNet2-S_checkpoint.pth.tar
  short_side: 256
  crop: 224
num_workers: 8
