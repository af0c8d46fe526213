# The quickstart's stages (configs relative to this file).
apr: {configs: [../apr_quickstart.yaml]}
rpr: {configs: [../rpr_quickstart.yaml]}
pe: {configs: [../pe_quickstart.yaml]}
# The PE trained without the remedy against copying the APR (for the comparison in the report).
pe_no_remedy: {configs: [../pe_quickstart.yaml], arguments: [--data.init_args.remedy, none]}
e2e: {configs: [../e2e_quickstart.yaml]}
# A classical baseline none of the paper's methods is: an EKF fusing the tested APR and RPR runs.
fusion_ekf: true
posenet: {configs: [../posenet_quickstart.yaml]}
apr_lstm: {configs: [../apr_lstm_quickstart.yaml]}
