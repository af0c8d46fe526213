"""Every method a report can show, with its label, what it reads and how far ahead it looks.

The one place a method's label lives: the report, the plots, the seed tables and the benchmarks
take it from here. A method is the ``method`` key a tested run writes into its ``metrics.json``.

Look-ahead is the number of frames after frame t whose images the pose of frame t depends on:
the delay, in frames, between an image arriving and its pose being known on a vehicle. A run
may record its own in ``metrics.json`` (``lookahead_frames``: the project's vote PE, whose
context is configurable); otherwise the table's applies. ``None`` is a smoother over the whole
sequence. The APR's heads each read one frame; the RPR's causal LSTM gives the pair (t, t+1)
from the pairs up to it, so it needs frame t+1; a window is frames t-1 … t+2 (docs/design.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    """A method of the report.

    Attributes:
        label: its name in tables and plots.
        reads: what it reads, in a few words.
        lookahead_frames: see the module docstring (None: the whole sequence).
        learned: whether it is trained (False: a classical filter).
        paper: whether it is one of the paper's methods (Table 1 or §6) rather than the project's.
    """

    label: str
    reads: str
    lookahead_frames: int | None
    learned: bool
    paper: bool = False

    @property
    def online(self) -> bool:
        return self.lookahead_frames is not None


METHODS: dict[str, Method] = {
    "posenet": Method("PoseNet", "one image", 0, True, paper=True),
    "apr": Method("APR-only", "one image (the APR's head of frame t)", 0, True, paper=True),
    "apr_lstm": Method("APR+LSTM", "images t-1, t (an LSTM over their features)", 0, True, paper=True),
    "vipr_paper": Method("ViPR (paper)", "APR poses of t-1, t, t+1 and RPR poses of their pairs (paper §3.3)", 2,
                         True, paper=True),
    "e2e": Method("ViPR E2E (paper §6)", "image t and the RPR LSTM's output for the pair (t, t+1)", 1, True,
                  paper=True),
    "e2e_zones3": Method("ViPR E2E, 3×3 zones (paper §6)", "image t and the RPR LSTM's output for the pair (t, t+1), "
                         "on 3 × 3 flow zones", 1, True, paper=True),
    "pe_online": Method("online PE (ours)", "each frame's APR pose and RPR step, state carried along the stream",
                        1, True),
    "pe_online_lag0": Method("online PE, lag 0 (ours)",
                             "each frame's APR pose and RPR step, state carried along the stream", 0, True),
    "pe_votes": Method("vote PE (ours)", "APR votes carried along the RPR over a context of frames around t", None,
                       True),
    "pe_votes_no_remedy": Method("vote PE, no remedy (ours)", "as the vote PE, trained on the APR's own training "
                                 "predictions", None, True),
    "vipr_project": Method("paper PE, residual + remedy (ours)", "as ViPR (paper), a correction of the APR trained "
                           "on augmented views", 2, True),
    "fusion_ekf": Method("EKF, lag 1", "each frame's APR pose and RPR step (error-state EKF, fixed-lag smoother)",
                         1, False),
    "fusion_ekf_causal": Method("EKF, lag 0", "each frame's APR pose and RPR step (error-state EKF)", 0, False),
    "fusion_ekf_rts": Method("EKF + RTS smoother", "the whole sequence's APR poses and RPR steps", None, False),
}

#: Table 1's columns first, in the paper's order; then the online fusions, then the smoothers.
ORDER = ("posenet", "apr", "apr_lstm", "vipr_paper", "e2e", "e2e_zones3", "fusion_ekf_causal", "pe_online_lag0",
         "fusion_ekf", "pe_online", "vipr_project", "pe_votes", "pe_votes_no_remedy", "fusion_ekf_rts")


#: Pairs compared seed by seed in a report over seeds: each method against the baseline of the
#: same look-ahead (the EKF at the same lag; the smoother beside the non-causal PE), and the
#: fusions against APR-only.
COMPARISONS = (("pe_online", "fusion_ekf"), ("pe_online_lag0", "fusion_ekf_causal"), ("pe_online", "apr"),
               ("fusion_ekf", "apr"), ("vipr_paper", "apr"), ("pe_votes", "fusion_ekf_rts"), ("pe_votes", "apr"))


def method(key: str) -> Method:
    """The method of ``key``; an unknown key (a user's own) is labelled by itself, and
    ``fusion_ekf_lag<k>`` is the EKF at a lag of k frames, ``e2e_zones<Z>`` the E2E variant on
    Z × Z flow zones."""
    if key in METHODS:
        return METHODS[key]
    if key.startswith("fusion_ekf_lag") and key[len("fusion_ekf_lag"):].isdigit():
        lag = int(key[len("fusion_ekf_lag"):])
        return Method(f"EKF, lag {lag}", METHODS["fusion_ekf"].reads, lag, False)
    if key.startswith("e2e_zones") and key[len("e2e_zones"):].isdigit():
        zones = int(key[len("e2e_zones"):])
        return Method(f"ViPR E2E, {zones}×{zones} zones", METHODS["e2e"].reads + f", on {zones} × {zones} flow zones",
                      1, True, paper=False)
    return Method(key, "", None, True)


def label(key: str) -> str:
    return method(key).label


def lookahead(key: str, metrics: dict | None = None) -> int | None:
    """A run's look-ahead in frames: its ``metrics.json`` says, else the table does."""
    if metrics and "lookahead_frames" in metrics:
        value = metrics["lookahead_frames"]
        return None if value is None else int(value)
    return method(key).lookahead_frames


def lookahead_text(frames: int | None, frame_rate_hz: float | None) -> str:
    """``"look-ahead 1 frame (0.29 s)"``; ``"whole sequence"`` for a smoother."""
    if frames is None:
        return "whole sequence"
    seconds = f" ({frames / frame_rate_hz:.2f} s)" if frame_rate_hz else ""
    return f"look-ahead {frames} frame{'s' if frames != 1 else ''}{seconds}"


def ordered(keys) -> list[str]:
    """``keys`` in :data:`ORDER`, then any others sorted."""
    keys = list(keys)
    return [key for key in ORDER if key in keys] + sorted(key for key in keys if key not in ORDER)
