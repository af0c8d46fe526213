# The stages of Industry scenario #3 with the paper's settings (configs relative to this file).
apr: {configs: [../apr_industry3.yaml]}
rpr: {configs: [../rpr_industry3.yaml]}
pe: {configs: [../pe_industry3.yaml]}
e2e: {configs: [../e2e_industry3.yaml]}
fusion_ekf: true
posenet: {configs: [../posenet_industry3.yaml]}
apr_lstm: {configs: [../apr_lstm_industry3.yaml]}
