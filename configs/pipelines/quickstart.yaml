# The quickstart's stages (configs relative to this file), in the order they run.
apr: {configs: [../apr_quickstart.yaml]}
rpr: {configs: [../rpr_quickstart.yaml]}
# ViPR as the paper has it: its PE over t-1, t, t+1 (reported as vipr_paper).
pe: {configs: [../pe_quickstart.yaml]}
# The project's fusions: the online PE (causal, one frame of look-ahead) and the vote PE (17 frames).
pe_online: {configs: [../pe_online_quickstart.yaml]}
pe_votes: {configs: [../pe_votes_quickstart.yaml]}
e2e: {configs: [../e2e_quickstart.yaml]}
# Classical baselines none of the paper's methods is: the EKF fusing the tested APR and RPR runs
# at the online PE's look-ahead (lag 1), causal (lag 0), and the RTS smoother beside the vote PE.
fusion_ekf: true
fusion_ekf_causal: true
fusion_ekf_rts: true
posenet: {configs: [../posenet_quickstart.yaml]}
apr_lstm: {configs: [../apr_lstm_quickstart.yaml]}
