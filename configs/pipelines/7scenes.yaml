# The stages of one 7-Scenes scene with the paper's settings (configs relative to this file).
# configs/cambridge.yaml runs the same plan: the pipeline's dataset section replaces the stage
# configs' own, so these settings are the paper's for either dataset.
apr: {configs: [../apr_7scenes.yaml]}
rpr: {configs: [../rpr_7scenes.yaml]}
# ViPR (paper): the paper's PE (vipr_paper); beside it the paper's inputs with the project's
# residual output and augmented remedy (vipr_project).
pe: {configs: [../pe_7scenes.yaml]}
pe_project: {configs: [../pe_7scenes.yaml], arguments: [--model.init_args.residual, "true", --data.init_args.remedy, augmented]}
e2e: {configs: [../e2e_7scenes.yaml]}
fusion_ekf: true
posenet: {configs: [../posenet_7scenes.yaml]}
apr_lstm: {configs: [../apr_lstm_7scenes.yaml]}
