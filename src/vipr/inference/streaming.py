"""Streaming ViPR (paper §3, Fig. 1): poses from a camera stream, one frame at a time.

A window is frames t-1, t, t+1, t+2 (docs/design.md §1): the APR sees t-1, t, t+1, the RPR the pairs
(t-1,t), (t,t+1), (t+1,t+2), and the PE returns the pose of frame t. Consecutive windows share
three frames and two pairs, so each frame's encoder features and each pair's zone features are
computed once, on arrival, and kept in ring buffers of the last three. A new frame costs

    one encoder forward + one flow (previous, new) + the APR heads + the RPR LSTMs + the PE,

instead of three encoder forwards and three flows per window (:mod:`vipr.inference.window`).
The APR heads run only where the PE reads them: the paper's 3-frame PE reads all three
positions of the window (three heads); a PE with a longer context reads only each window's
centre prediction, so only frame t's head runs.

Latency: the pose of frame t is known once frame t+2 has arrived, i.e. :data:`LATENCY_FRAMES`
= 2 frames behind the newest; the first pose (frame 1) comes with the 4th frame, and frame 0 and
the last two frames of a stream get none. A PE with a context of K > 3 frames (``model.context``)
reads the centre predictions of the last K windows, kept in a third ring buffer, and returns the
pose of the middle one: K // 2 frames more latency, and the first and last K // 2 frames that
the 3-frame PE covers get none (offline, ``vipr test`` fills them with a shorter context).

Preprocessing is training's (:mod:`vipr.inference.settings`): APR frames resized like
``load_rgb(path, data.short_side)``, centre-cropped by ``WindowAugmentation(train=False)`` and
normalised with the APR's buffers; flow frames resized like ``load_rgb(path, flow.short_side)``
and cropped by the RPR run's :class:`~vipr.flow.preprocessing.FlowPreprocessing`, then the flow
backend and :func:`~vipr.flow.zones.zone_features` with the run's units — the path the flow cache
fills (:meth:`vipr.flow.cache.FlowCache.zone_features_from_files`).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vipr.core.errors import ConfigError
from vipr.core.images import resized_rgb
from vipr.data.records import CENTRE
from vipr.flow.backend import FlowBackend
from vipr.flow.preprocessing import FlowPreprocessing
from vipr.flow.zones import zone_features
from vipr.inference.settings import InputSettings, input_settings, pe_stage_checkpoints
from vipr.inference.deployable import DeployedEncoder, DeployedHeads, DeployedPE, DeployedRPR
from vipr.stages.apr import APRModule
from vipr.stages.checkpoints import load_stage
from vipr.stages.pe import PEModule
from vipr.stages.rpr import RPRModule

#: Frames between the newest frame and the frame whose pose is output (window t-1 … t+2).
LATENCY_FRAMES = 2



def streaming_threads(device: str | torch.device = "cpu", overlap: bool = True) -> int:
    """The torch intra-op threads for streaming on ``device``: with ``overlap`` on a CPU, half of
    torch's default, since the encoder and the flow thread run at the same time and each would
    otherwise spread its ops over every core and wait on the other's (benchmarks/README.md,
    latency); else torch's default."""
    default = torch.get_num_threads()
    return max(1, default // 2) if overlap and torch.device(device).type == "cpu" else default

@dataclass(frozen=True)
class StreamingPose:
    """The pose of frame ``frame`` (its index in the stream): ``position (3,)`` metres, camera
    centre in the world; ``quaternion (4,)`` (w, x, y, z), unit, camera-to-world; and, from a
    method that gives one (the online PE), ``covariance (2, 3, 3)``: the position's (world axes,
    m²) and the rotation's (rotation vector in the camera frame, rad²)."""

    frame: int
    position: torch.Tensor
    quaternion: torch.Tensor
    covariance: torch.Tensor | None = None


class StreamingViPR:
    """Online ViPR: :meth:`push` each frame; it returns the pose of frame ``index - 2`` (or None).

    Args:
        apr, rpr, pe: the trained stage modules (``APRModule`` with 3 frames, ``RPRModule``, a
            PE with ``estimate(p, q, dp, dq)``), e.g. from :meth:`from_checkpoints`.
        settings: how training prepared their inputs (:func:`vipr.inference.settings.input_settings`).
        device: where the networks run; a CPU flow backend (DIS) computes on the host.
        flow_backend: built from ``settings.flow`` when None.
        overlap: compute the new pair's flow and the window's heads, RPR and PE in a second
            thread while the new frame's encoder forward runs (same numbers, see :meth:`push`).

    Example::

        vipr = StreamingViPR.from_checkpoints("runs/quickstart/pe/checkpoints/last.ckpt")
        for frame in video_frames("drive.avi"):
            pose = vipr.push(frame.bgr)      # BGR uint8 (H, W, 3), as OpenCV decodes
            if pose is not None:
                print(pose.frame, pose.position, pose.quaternion)
    """

    #: The PE's stage module and stage tag (the online PE's subclass has its own).
    pe_class: type = PEModule
    pe_stage: str = "pe"

    def __init__(self, apr, rpr, pe, settings: InputSettings, *, device: str | torch.device = "cpu",
                 flow_backend: FlowBackend | None = None, overlap: bool = True):
        if apr.network.frames != 3:
            raise ConfigError(f"ViPR needs the 3-frame APR (t-1, t, t+1), got an APR with frames={apr.network.frames}")
        self.device = torch.device(device)
        self.settings = settings
        self.modules = (apr, rpr, pe)  # the stage modules, e.g. for vipr.inference.window
        self.checkpoints: dict[str, str] = {}  # where they came from (set by from_checkpoints)
        self.encoder = DeployedEncoder(apr).to(self.device).eval()
        self.heads = DeployedHeads(apr).to(self.device).eval()
        self.rpr = DeployedRPR(rpr).to(self.device).eval()
        self.pe = DeployedPE(pe).to(self.device).eval()
        self.context = int(getattr(getattr(pe, "hparams", None), "context", 3))
        #: Frames between the newest frame and the frame whose pose is output.
        self.latency = LATENCY_FRAMES + (self.context // 2 if self.context > 3 else 0)
        self.flow_backend = flow_backend if flow_backend is not None else settings.flow.build_backend()
        self.flow_device = self.device if self.flow_backend.device_policy == "input" else torch.device("cpu")
        self.flow_backend.to(self.flow_device)
        self.flow_preprocessing = FlowPreprocessing(settings.flow.short_side, settings.flow.crop)
        # One worker: the flow backend (an OpenCV object for DIS) is only ever used from it.
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vipr-flow") if overlap else None
        self.reset()

    @classmethod
    def from_checkpoints(cls, pe_checkpoint: str | Path, apr_checkpoint: str | Path | None = None,
                         rpr_checkpoint: str | Path | None = None, *, device: str | torch.device = "cpu",
                         flow_weights: str | None = None, overlap: bool = True) -> StreamingViPR:
        """Load the three stages; the APR and RPR paths default to those the PE was trained on
        (recorded in its checkpoint).

        ``flow_weights`` replaces the RPR run's flow weights path (a FlowNet2-S file that has moved).
        """
        pe = load_stage(pe_checkpoint, cls.pe_class, key="pe_checkpoint")
        if apr_checkpoint is None or rpr_checkpoint is None:
            trained_on = pe_stage_checkpoints(pe_checkpoint, cls.pe_stage)
            apr_checkpoint, rpr_checkpoint = apr_checkpoint or trained_on[0], rpr_checkpoint or trained_on[1]
        apr = load_stage(apr_checkpoint, APRModule, key="apr_checkpoint")
        rpr = load_stage(rpr_checkpoint, RPRModule, key="rpr_checkpoint")
        settings = input_settings(apr_checkpoint, rpr_checkpoint)
        if flow_weights is not None:
            settings = dataclasses.replace(settings, flow=dataclasses.replace(settings.flow, weights=flow_weights))
        vipr = cls(apr, rpr, pe, settings, device=device, overlap=overlap)
        vipr.checkpoints = {"pe": str(pe_checkpoint), "apr": str(apr_checkpoint), "rpr": str(rpr_checkpoint)}
        return vipr

    def reset(self) -> None:
        """Forget the stream (start of a new sequence)."""
        self.frames_seen = 0
        self.features: deque[torch.Tensor] = deque(maxlen=3)  # (features,) of the last 3 frames
        self.zones: deque[torch.Tensor] = deque(maxlen=3)  # (2·zones²,) of the last 3 pairs
        # With a PE context K > 3: the centre predictions (p, q, dp, dq), (1, ·) each, of the last K windows.
        self.track: deque[tuple[torch.Tensor, ...]] = deque(maxlen=self.context)
        self.previous_flow_frame: torch.Tensor | None = None

    # -- the pieces of one step (also timed one by one in benchmarks/latency.py) -----------
    def encoder_input(self, bgr: np.ndarray) -> torch.Tensor:
        """``(1, 3, crop, crop)`` float in [0, 1] on the device: resized, converted, centre-cropped.

        The crop is ``WindowAugmentation(train=False)``'s (kornia's CenterCrop, top-left corner
        ``((H - crop) // 2, (W - crop) // 2)``, bit-identical, pinned by tests/inference/test_inference.py)
        done by slicing, which is cheaper than kornia's general warp path.
        """
        image = resized_rgb(bgr, self.settings.short_side)
        crop = self.settings.crop
        height, width = image.shape[-2:]
        if crop is None:
            return image[None].to(self.device).float().div_(255.0)
        if height < crop or width < crop:
            raise ValueError(f"frame {width}×{height} after resizing to short side {self.settings.short_side} "
                             f"is smaller than the APR crop {crop}")
        top, left = (height - crop) // 2, (width - crop) // 2
        return image[None, :, top:top + crop, left:left + crop].to(self.device).float().div_(255.0)

    def flow_input(self, bgr: np.ndarray) -> torch.Tensor:
        """``(1, 3, h, w)`` uint8 RGB for the flow backend, prepared as the flow cache prepares files."""
        image = self.flow_preprocessing.apply(resized_rgb(bgr, self.settings.flow.short_side))
        return image[None].to(self.flow_device)

    def pair_zones(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """Zone features ``(2·zones²,)`` of the pair (first → second), on the networks' device."""
        flow = self.flow_backend(first, second)
        return zone_features(flow, self.settings.flow.zones, self.settings.flow.units)[0].to(self.device)

    def predictions(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """What the PE reads of the buffered window: the APR's ``p``, ``q`` and the RPR's ``Δp``, ``Δq``.

        With the 3-frame PE all three window positions, ``(1, 3, 3)``, ``(1, 3, 4)``, ``(1, 3, 3)``,
        ``(1, 3, 4)``; with a longer context only the centre (frame t, pair (t, t+1)), ``(1, 3)``,
        ``(1, 4)``, ``(1, 3)``, ``(1, 4)``: the other positions' outputs would go unused.
        """
        features = torch.stack(tuple(self.features))[None]
        zones = torch.stack(tuple(self.zones))[None]
        if self.context == 3:
            return (*self.heads(features), *self.rpr(zones))
        dp, dq = self.rpr(zones)
        return (*self.heads.at(features, CENTRE), dp[:, CENTRE], dq[:, CENTRE])

    def context_inputs(self) -> tuple[torch.Tensor, ...]:
        """The centre predictions of the last K windows as the PE takes them, ``(1, K, ·)`` each."""
        return tuple(torch.stack(parts, dim=1) for parts in zip(*self.track))

    def estimate(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """APR heads, RPR and PE on the buffered window: ``p_t (1, 3)``, ``q_t (1, 4)``.

        With a PE context K > 3 the window's centre predictions join the last K windows' and the
        pose is that of their middle one, None until K windows have passed.
        """
        predictions = self.predictions()
        if self.context == 3:
            return self.pe(*predictions)
        self.track.append(predictions)
        if len(self.track) < self.context:
            return None
        return self.pe(*self.context_inputs())

    def _flow_and_estimate(self, index: int, flow_frame: torch.Tensor) -> StreamingPose | None:
        """The new pair's zone features, then the window ending at frame ``index`` if it is complete."""
        with torch.inference_mode():
            if self.previous_flow_frame is not None:
                self.zones.append(self.pair_zones(self.previous_flow_frame, flow_frame))
            self.previous_flow_frame = flow_frame
            if len(self.features) < 3 or len(self.zones) < 3:
                return None
            # Window index-3 … index: APR on frames index-3 … index-1 (buffered), RPR on its pairs.
            estimate = self.estimate()
            if estimate is None:
                return None
            p_t, q_t = estimate
            return StreamingPose(index - self.latency, p_t[0].float().cpu(), q_t[0].float().cpu())

    @torch.inference_mode()
    def push(self, bgr: np.ndarray) -> StreamingPose | None:
        """Take the next frame ``(H, W, 3)`` uint8 BGR; return the pose of the frame ``latency`` back, or None.

        The window ending at frame n (t+2 = n) needs the features of frames n-3 … n-1, all
        buffered, and the new pair's flow; frame n's own features are for the next two windows.
        So the flow and the window's heads, RPR and PE do not wait for frame n's encoder forward:
        with ``overlap`` they run in a second thread while it runs (OpenCV and torch release the
        GIL), and the pose is ready when both are.
        """
        index, flow_frame, image = self.arrive(bgr)
        if self.executor is None:
            result = self._flow_and_estimate(index, flow_frame)
            features = self.encoder(image)[0]
        else:
            pending = self.executor.submit(self._flow_and_estimate, index, flow_frame)
            features = self.encoder(image)[0]
            result = pending.result()
        self.features.append(features)
        return result

    def arrive(self, bgr: np.ndarray) -> tuple[int, torch.Tensor, torch.Tensor]:
        """A new frame ``(H, W, 3)`` uint8 BGR: its index in the stream, and its flow and encoder inputs."""
        if not isinstance(bgr, np.ndarray) or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            shape = getattr(bgr, "shape", type(bgr).__name__)
            raise ValueError(f"frame must be a (H, W, 3) uint8 BGR array, got {shape}")
        index = self.frames_seen
        self.frames_seen += 1
        return index, self.flow_input(bgr), self.encoder_input(bgr)

    def close(self) -> None:
        """Stop the overlap thread (also at exit)."""
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
