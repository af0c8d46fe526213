# The quickstart's stages: the CPU recipes (relative to this file), in the order they run; the
# pipeline's dataset section, run folders and checkpoints complete them.
apr: {configs: [../recipes/cpu/apr.yaml]}
rpr: {configs: [../recipes/cpu/rpr.yaml]}
# ViPR as the paper has it: its PE over t-1, t, t+1 (reported as vipr_paper).
pe: {configs: [../recipes/cpu/pe.yaml]}
# The project's fusions: the online PE (causal, one frame of look-ahead) and the vote PE (17 frames).
pe_online: {configs: [../recipes/cpu/pe_online.yaml]}
pe_votes: {configs: [../recipes/cpu/pe_votes.yaml]}
# On one core too: it is ready when the vote PE (one thread) is still training, and would
# otherwise wait for both cores.
e2e: {configs: [../recipes/cpu/e2e.yaml], threads: share}
# Classical baselines none of the paper's methods is: the EKF fusing the tested APR and RPR runs
# at the online PE's look-ahead (lag 1), causal (lag 0), and the RTS smoother beside the vote PE.
fusion_ekf: true
fusion_ekf_causal: true
fusion_ekf_rts: true
# The image baselines train on a share of the cores (one of two), beside the one-thread RPR and PE
# stages (the pipeline's jobs: 2): two small trainings side by side get more out of two cores
# than one on both (docs/configuration.md, "Stages side by side").
posenet: {configs: [../recipes/cpu/posenet.yaml], threads: share}
apr_lstm: {configs: [../recipes/cpu/apr_lstm.yaml], threads: share}
