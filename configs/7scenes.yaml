# ViPR on the released 7-Scenes, one model per scene as the paper, for a GPU:
#   vipr fetch 7scenes --out data/7scenes && vipr pipeline --config configs/7scenes.yaml
# Every stage per scene into runs/7scenes/<scene>/<stage>, then runs/7scenes/report.md: the
# paper's Table 1 with a row per scene. Fewer scenes: --data.scenes '[chess, fire]'.
name: 7scenes
out: runs/7scenes
dataset: datasets/7scenes.yaml
scenes: [chess, fire, heads, office, pumpkin, redkitchen, stairs]
stages: pipelines/paper.yaml
