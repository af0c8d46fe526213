# The paper's scenario #3 end to end, for a GPU: vipr pipeline --config configs/industry3.yaml
# FlowNet2-S weights: put FlowNet2-S_checkpoint.pth.tar in the working directory (or edit
# rpr_industry3.yaml / e2e_industry3.yaml); ImageNet GoogLeNet via --model.pretrained_backbone there.
name: industry3
out: runs/industry3
data:
  root: data/industry3
  preset: industry3
  seed: 0
stages:
  apr: [configs/apr_industry3.yaml]
  rpr: [configs/rpr_industry3.yaml]
  pe: [configs/pe_industry3.yaml]
  posenet: [configs/posenet_industry3.yaml]
  apr_lstm: [configs/apr_lstm_industry3.yaml]
  e2e: [configs/e2e_industry3.yaml]
  fusion_ekf: []
