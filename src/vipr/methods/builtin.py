"""The methods vipr ships: the paper's (Table 1 and §6) and the project's, in the order they run.

The APR's heads each read one frame; the RPR's causal LSTM gives the pair (t, t+1) from the pairs
up to it, so it needs frame t+1; a window is frames t-1 … t+2 (docs/design.md §1).
"""

from __future__ import annotations

from vipr.methods.registry import Method, Row, register

APR_AND_RPR = ("apr", "rpr")
EKF = "vipr.baselines.fusion:fuse_stage"  # vipr.baselines.fusion.COMPUTE
EKF_READS = "each frame's APR pose and RPR step (error-state EKF"
ONLINE_READS = "each frame's APR pose and RPR step, state carried along the stream"

# The report's order: Table 1's columns first, in the paper's order; then the online fusions by
# look-ahead, each beside the EKF at the same lag; then the smoothers.
register(Method("apr", {"apr": Row("APR-only", "one image (the APR's head of frame t)", 0, True, paper=True,
                                   rank=20)}, configs=("recipes/cpu/apr.yaml",)))
register(Method("rpr", {"rpr": Row("RPR", "the flow of the pairs up to (t, t+1)", 1, True, paper=True)},
                configs=("recipes/cpu/rpr.yaml",)))
register(Method("pe", {"vipr_paper": Row("ViPR (paper)", "APR poses of t-1, t, t+1 and RPR poses of their pairs "
                                         "(paper §3.3)", 2, True, paper=True, rank=40)},
                built_on=APR_AND_RPR, checkpoints="data", configs=("recipes/cpu/pe.yaml",),
                compare=(("vipr_paper", "apr"),)))
register(Method("pe_no_remedy", {"pe_votes_no_remedy": Row(
    "vote PE, no remedy (ours)", "as the vote PE, trained on the APR's own training predictions", None, True,
    rank=130)}, built_on=APR_AND_RPR, checkpoints="data"))
register(Method("pe_project", {"vipr_project": Row(
    "paper PE, residual + remedy (ours)", "as ViPR (paper), a correction of the APR trained on augmented views",
    2, True, rank=110)}, built_on=APR_AND_RPR, checkpoints="data"))
register(Method("pe_online", {"pe_online": Row("online PE (ours)", ONLINE_READS, 1, True, rank=100),
                              "pe_online_lag0": Row("online PE, lag 0 (ours)", ONLINE_READS, 0, True, rank=80)},
                built_on=APR_AND_RPR, checkpoints="data", configs=("recipes/cpu/pe_online.yaml",),
                compare=(("pe_online", "fusion_ekf"), ("pe_online_lag0", "fusion_ekf_causal"), ("pe_online", "apr"))))
register(Method("pe_votes", {"pe_votes": Row("vote PE (ours)", "APR votes carried along the RPR over a context of "
                                             "frames around t", None, True, rank=120)},
                built_on=APR_AND_RPR, checkpoints="data", configs=("recipes/cpu/pe_votes.yaml",),
                compare=(("pe_votes", "fusion_ekf_rts"), ("pe_votes", "apr"))))
register(Method("e2e", {
    "e2e": Row("ViPR E2E (paper §6)", "image t and the RPR LSTM's output for the pair (t, t+1)", 1, True,
               paper=True, rank=50),
    "e2e_zones3": Row("ViPR E2E, 3×3 zones (paper §6)", "image t and the RPR LSTM's output for the pair (t, t+1), "
                      "on 3 × 3 flow zones", 1, True, paper=True, rank=60)},
    built_on=APR_AND_RPR, checkpoints="model", configs=("recipes/cpu/e2e.yaml",)))
register(Method("fusion_ekf", {"fusion_ekf": Row("EKF, lag 1", f"{EKF_READS}, fixed-lag smoother)", 1, False,
                                                 rank=90)},
                make="compute", built_on=APR_AND_RPR, compute=EKF, compute_options={"lag": 1},
                compare=(("fusion_ekf", "apr"),)))
register(Method("fusion_ekf_causal", {"fusion_ekf_causal": Row("EKF, lag 0", f"{EKF_READS})", 0, False, rank=70)},
                make="compute", built_on=APR_AND_RPR, compute=EKF, compute_options={"lag": 0}))
register(Method("fusion_ekf_rts", {"fusion_ekf_rts": Row("EKF + RTS smoother", "the whole sequence's APR poses and "
                                                         "RPR steps", None, False, rank=140)},
                make="compute", built_on=APR_AND_RPR, compute=EKF, compute_options={"lag": None}))
register(Method("posenet", {"posenet": Row("PoseNet", "one image", 0, True, paper=True, rank=10)},
                configs=("recipes/cpu/posenet.yaml",)))
register(Method("apr_lstm", {"apr_lstm": Row("APR+LSTM", "images t-1, t (an LSTM over their features)", 0, True,
                                             paper=True, rank=30)}, configs=("recipes/cpu/apr_lstm.yaml",)))
