# The released 7-Scenes (640×480, read as released): the paper's 224² centre crops. One scene at a
# time, as the paper trains one model per scene: --dataset.scenes '[fire]'.
root: data/7scenes
scenes: [chess]
short_side: 256
crop: 224
flow:
  backend: flownet2s
  weights: FlowNet2-S_checkpoint.pth.tar
  short_side: 256
  crop: 224
num_workers: 8
