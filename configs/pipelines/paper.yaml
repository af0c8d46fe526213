# The stages with the paper's settings (recipes relative to this file), for 7-Scenes, Cambridge
# and the Industry scenarios: the pipeline's dataset section, run folders and checkpoints complete them.
apr: {configs: [../recipes/paper/apr.yaml]}
rpr: {configs: [../recipes/paper/rpr.yaml]}
# ViPR (paper): the paper's PE (vipr_paper); beside it the paper's inputs with the project's
# residual output and augmented remedy (vipr_project).
pe: {configs: [../recipes/paper/pe.yaml]}
pe_project: {configs: [../recipes/paper/pe.yaml], arguments: [--model.init_args.residual, "true", --data.init_args.remedy, augmented]}
# The project's online PE (causal, look-ahead 1) beside the EKF at the same lag and at lag 0.
pe_online: {configs: [../recipes/paper/pe_online.yaml]}
e2e: {configs: [../recipes/paper/e2e.yaml]}
fusion_ekf: true
fusion_ekf_causal: true
posenet: {configs: [../recipes/paper/posenet.yaml]}
apr_lstm: {configs: [../recipes/paper/apr_lstm.yaml]}
