"""The online PE on a camera stream: each frame's pose (and covariance) once ``lookahead`` more have arrived.

The online PE (:mod:`vipr.stages.online_pe`) reads at frame n the APR's pose of frame n and the
RPR's relative pose of the pair (n-1, n); its state carries everything before. So a new frame
costs one encoder forward, one flow (previous, new), frame n's APR head, the RPR's LSTMs over the
last two pairs (it is causal: its output for the pair (n-1, n) needs no later pair) and one step
of the PE. With ``overlap``, a second thread runs, while the encoder runs, everything that does
not need frame n's image features: the flow of the new pair, the RPR and the step's prediction by
dead reckoning (:meth:`~vipr.nets.online_pe.OnlineFusionNet.predict`). Only the APR head and the
step's update with the APR's pose (:meth:`~vipr.nets.online_pe.OnlineFusionNet.update`) wait for the
encoder; the arithmetic is the same either way.

The stream starts as the offline pass does (:func:`vipr.stages.pe_tracks.make_tracks`): frame 0 gives
only the first flow pair; frame 1's APR pose starts the state; from frame 2 on every frame is one
step. With look-ahead 0 the pose of frame n comes with frame n (frame 1's is the APR's own), with
look-ahead 1 with frame n+1. The same numbers as ``vipr test`` over the same frames
(tests/stages/test_online_pe.py).
"""

from __future__ import annotations

import numpy as np
import torch

from vipr.core.errors import ConfigError
from vipr.data.records import CENTRE
from vipr.inference.streaming import StreamingPose, StreamingViPR
from vipr.stages import checkpoints
from vipr.stages.online_pe import STAGE, OnlinePEModule


class StreamingOnlinePE(StreamingViPR):
    """Online fusion frame by frame: :meth:`push` returns the pose of frame ``index - lookahead`` or None.

    Args: as :class:`~vipr.inference.streaming.StreamingViPR`, with ``pe`` an
    :class:`~vipr.stages.online_pe.OnlinePEModule`. The APR must regress each frame on its own
    (no temporal LSTM).
    """

    pe_class = OnlinePEModule
    pe_stage = STAGE

    def __init__(self, apr, rpr, pe, settings, **kwargs):
        if not apr.per_frame:
            raise ConfigError("the online PE needs an APR that regresses each frame on its own (model.temporal: none)")
        super().__init__(apr, rpr, pe, settings, **kwargs)
        self.online = pe
        self.latency = int(pe.hparams.lookahead)

    def reset(self) -> None:
        super().reset()
        self.state = None

    def _pair_and_predict(self, flow_frame: torch.Tensor):
        """The new pair's zone features and, from the third frame on, the RPR's step over the
        last two pairs (index-1 → index) and the PE's prediction with it (None before)."""
        with torch.inference_mode():
            if self.previous_flow_frame is not None:
                self.zones.append(self.pair_zones(self.previous_flow_frame, flow_frame))
            self.previous_flow_frame = flow_frame
            if self.state is None:
                return None
            dp, dq = self.rpr(torch.stack(tuple(self.zones)[-2:])[None])
            return self.online.network.predict(self.state, dp[:, -1], dq[:, -1])

    @torch.inference_mode()
    def push(self, bgr: np.ndarray) -> StreamingPose | None:
        """Take the next frame ``(H, W, 3)`` uint8 BGR; return the pose of frame ``index - latency``, or None."""
        index, flow_frame, image = self.arrive(bgr)
        if self.executor is None:
            prior = self._pair_and_predict(flow_frame)
            features = self.encoder(image)
        else:
            pending = self.executor.submit(self._pair_and_predict, flow_frame)
            features = self.encoder(image)
            prior = pending.result()
        if index == 0:
            return None
        z_p, z_q = self.heads.frame(features, CENTRE)
        if index == 1:
            self.state = self.online.network.start(z_p, z_q)
            if self.latency:
                return None
            covariance = self.online.start_covariance(1)
            return StreamingPose(1, z_p[0].float().cpu(), self.state[1][0].float().cpu(), covariance[0].float().cpu())
        self.state, p, q, covariance = self.online.streaming_update(self.state, prior, z_p, z_q)
        return StreamingPose(index - self.latency, p[0].float().cpu(), q[0].float().cpu(), covariance[0].float().cpu())


def open_stream(pe_checkpoint, *args, **kwargs) -> StreamingViPR:
    """The streaming runtime of the PE checkpoint at ``pe_checkpoint``: :class:`StreamingOnlinePE`
    for an online PE's, :class:`~vipr.inference.streaming.StreamingViPR` for the window PEs'
    (arguments as :meth:`StreamingViPR.from_checkpoints`)."""
    from pathlib import Path

    path = Path(pe_checkpoint).expanduser()
    stage = checkpoints.read_checkpoint(path, key="pe_checkpoint", mmap=True).get(checkpoints.STAGE) if path.is_file() else None
    runtime = StreamingOnlinePE if stage == STAGE else StreamingViPR
    return runtime.from_checkpoints(pe_checkpoint, *args, **kwargs)
