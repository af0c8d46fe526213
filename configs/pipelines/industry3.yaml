# The stages of Industry scenario #3 with the paper's settings (configs relative to this file).
apr: {configs: [../apr_industry3.yaml]}
rpr: {configs: [../rpr_industry3.yaml]}
# ViPR's column: the paper's PE; beside it the project's (residual output, augmented remedy).
pe: {configs: [../pe_industry3.yaml], arguments: [--model.init_args.method, vipr]}
pe_project: {configs: [../pe_industry3.yaml], arguments: [--model.init_args.residual, "true", --data.init_args.remedy, augmented, --model.init_args.method, vipr_project]}
e2e: {configs: [../e2e_industry3.yaml]}
fusion_ekf: true
posenet: {configs: [../posenet_industry3.yaml]}
apr_lstm: {configs: [../apr_lstm_industry3.yaml]}
