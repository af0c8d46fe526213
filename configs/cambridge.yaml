# ViPR on Cambridge Landmarks, one model per landmark, for a GPU:
#   vipr fetch cambridge --out data/cambridge && vipr pipeline --config configs/cambridge.yaml
# Every stage per landmark into runs/cambridge/<landmark>/<stage>, then runs/cambridge/report.md
# with a row per landmark. The stage settings are the paper's (configs/pipelines/paper.yaml).
name: cambridge
out: runs/cambridge
dataset: datasets/cambridge.yaml
scenes: [KingsCollege, OldHospital, ShopFacade, StMarysChurch, GreatCourt, Street]
stages: pipelines/paper.yaml
