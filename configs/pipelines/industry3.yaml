# The stages of Industry scenario #3 with the paper's settings (configs relative to this file).
apr: {configs: [../apr_industry3.yaml]}
rpr: {configs: [../rpr_industry3.yaml]}
# ViPR (paper): the paper's PE (vipr_paper); beside it the paper's inputs with the project's
# residual output and augmented remedy (vipr_project).
pe: {configs: [../pe_industry3.yaml]}
pe_project: {configs: [../pe_industry3.yaml], arguments: [--model.init_args.residual, "true", --data.init_args.remedy, augmented]}
# The project's online PE (causal, look-ahead 1) beside the EKF at the same lag and at lag 0.
pe_online: {configs: [../pe_online_industry3.yaml]}
e2e: {configs: [../e2e_industry3.yaml]}
fusion_ekf: true
fusion_ekf_causal: true
posenet: {configs: [../posenet_industry3.yaml]}
apr_lstm: {configs: [../apr_lstm_industry3.yaml]}
