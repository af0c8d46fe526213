"""``vipr export``: the trained ViPR networks as ``torch.export`` programs for deployment on a vehicle.

    vipr export --pe_checkpoint runs/quickstart/pe/checkpoints/last.ckpt --out exported/

writes into ``--out``:

=====================  ================================================================================
``apr_encoder.pt2``    ``(N, 3, H, W)`` centre-cropped RGB in [0, 1] → ``(N, F)`` features (normalisation inside)
``apr_heads.pt2``      ``(B, 3, F)`` features of t-1, t, t+1 → ``p (B, 3, 3)`` metres, ``q (B, 3, 4)``
``rpr.pt2``            ``(B, 3, 2·zones²)`` zone features (pixels) → ``Δp (B, 3, 3)``, ``Δq (B, 3, 4)``
``pe.pt2``             ``p, q, Δp, Δq`` → ``p_t (B, 3)`` metres, ``q_t (B, 4)`` (w, x, y, z)
``vipr_export.json``   the preprocessing (sizes, crop, flow backend and settings), shapes, conventions
=====================  ================================================================================

The encoder and heads are separate programs so that a streaming runtime can encode each frame
once and reuse its features across three windows (:mod:`vipr.inference.streaming`). The batch
dimension is dynamic. Load with ``torch.export.load(path).module()`` (or compile ahead of time
with AOTInductor for C++). TorchScript is deprecated in torch 2.14 and ONNX would need the
``onnx``/``onnxscript`` packages, so ``torch.export`` it is.

The optical flow is **not** in the exported graphs: DIS is OpenCV code, and the resize, crop and
zone averaging around it stay in the runtime (the JSON says exactly which). A runtime computes
zone features as :func:`vipr.flow.zones.zone_features` does: the mean u and v of the flow over
``flow.zones`` × ``flow.zones`` area zones (16 by default), all u zones row-major, then all v zones.
"""

from __future__ import annotations

import warnings
from functools import partial
from pathlib import Path

import torch
from torch import nn
from torch.export import Dim

from vipr.flow.zones import feature_size
from vipr.inference.streaming import StreamingViPR
from vipr.core.files import atomic_write_by, atomic_write_json

NAMES = ("apr_encoder", "apr_heads", "rpr", "pe")
#: The online PE's programs: one frame's APR head, the RPR over the last two pairs, one PE step.
ONLINE_NAMES = ("apr_encoder", "apr_head", "rpr", "pe_step")
MANIFEST = "vipr_export.json"


def names(vipr: StreamingViPR) -> tuple[str, ...]:
    return ONLINE_NAMES if hasattr(vipr, "online") else NAMES


def example_inputs(vipr: StreamingViPR, batch: int = 2) -> dict[str, tuple[torch.Tensor, ...]]:
    """Example inputs of each exported program (random; batch 2 so that the batch stays dynamic)."""
    device, settings = vipr.device, vipr.settings
    height, width = (settings.crop, settings.crop) if settings.crop is not None else settings.image_size
    features = vipr.encoder.encoder.features
    encoder = (torch.rand(batch, 3, height, width, device=device),)
    if hasattr(vipr, "online"):
        q = torch.nn.functional.normalize(torch.randn(batch, 4, device=device), dim=-1)
        state = vipr.online.network.start(torch.randn(batch, 3, device=device), q)
        return {"apr_encoder": encoder, "apr_head": (torch.randn(batch, features, device=device),),
                "rpr": (torch.randn(batch, 2, feature_size(settings.flow.zones), device=device),),
                "pe_step": (*state, torch.randn(batch, 3, device=device), q, 0.1 * torch.randn(batch, 3, device=device),
                            q)}
    context = vipr.context
    q = torch.nn.functional.normalize(torch.randn(batch, context, 4, device=device), dim=-1)
    return {
        "apr_encoder": encoder,
        "apr_heads": (torch.randn(batch, 3, features, device=device),),
        "rpr": (torch.randn(batch, 3, feature_size(settings.flow.zones), device=device),),
        "pe": (torch.randn(batch, context, 3, device=device), q, 0.1 * torch.randn(batch, context, 3, device=device), q),
    }


def stage_modules(vipr: StreamingViPR) -> dict[str, nn.Module]:
    if hasattr(vipr, "online"):
        from vipr.data.records import CENTRE
        from vipr.inference.deployable import DeployedFrameHead, OnlinePEStep

        return {"apr_encoder": vipr.encoder, "apr_head": DeployedFrameHead(vipr.heads, CENTRE), "rpr": vipr.rpr,
                "pe_step": OnlinePEStep(vipr.online).to(vipr.device)}
    return {"apr_encoder": vipr.encoder, "apr_heads": vipr.heads, "rpr": vipr.rpr, "pe": vipr.pe}


def export_programs(vipr: StreamingViPR) -> dict[str, torch.export.ExportedProgram]:
    """``torch.export`` each stage of ``vipr`` (eval mode) with a dynamic batch dimension."""
    inputs = example_inputs(vipr)
    programs = {}
    for name, module in stage_modules(vipr).items():
        batch = Dim("batch")
        dynamic = tuple({0: batch} for _ in inputs[name])
        with warnings.catch_warnings():
            # nn.LSTM's flat weight list is re-assigned while tracing; harmless here.
            warnings.filterwarnings("ignore", message="The tensor attributes .*_flat_weights")
            programs[name] = torch.export.export(module.eval(), inputs[name], dynamic_shapes=dynamic)
    return programs


ONNX_EXTRA = 'ONNX export needs the onnx extra: pip install "vipr[onnx]" (onnx, onnxscript, onnxruntime)'


def export_onnx(vipr: StreamingViPR, out: str | Path, checkpoints: dict[str, str] | None = None) -> dict[str, Path]:
    """Write each stage as ``<name>.onnx`` (dynamic batch dimension) and the manifest into ``out``.

    torch's ONNX exporter (``dynamo=True``) traces the same programs as :func:`export_programs`;
    ONNX Runtime or TensorRT runs them (tests/inference/test_export.py compares them with the eager stages).
    """
    import importlib.util

    from vipr.core.errors import ConfigError

    if any(importlib.util.find_spec(name) is None for name in ("onnx", "onnxscript")):
        raise ConfigError(ONNX_EXTRA)
    out = Path(out).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    inputs, paths = example_inputs(vipr), {}
    for name, module in stage_modules(vipr).items():
        paths[name] = atomic_write_by(out / f"{name}.onnx", partial(write_onnx, module, inputs[name]))
    atomic_write_json(out / MANIFEST, {**manifest(vipr, checkpoints or {}), "format": "vipr-export-onnx-v1",
                                       "programs": {name: f"{name}.onnx" for name in names(vipr)}})
    return paths


def write_onnx(module: nn.Module, inputs: tuple[torch.Tensor, ...], path: str) -> None:
    """``module`` traced on ``inputs`` as the ONNX graph ``path``, its batch dimension dynamic."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The tensor attributes .*_flat_weights")
        # The weights inside the graph (external_data=False): torch's default writes them to a
        # ``<file>.data`` beside it, named after the temp file, which the manifest does not list
        # and a copy of the folder's graphs would leave behind. Each graph is far below
        # protobuf's 2 GB limit (a torchvision encoder's weights are tens of MB).
        torch.onnx.export(module.eval(), inputs, path, dynamo=True, verbose=False, external_data=False,
                          dynamic_shapes=tuple({0: Dim("batch")} for _ in inputs))


def manifest(vipr: StreamingViPR, checkpoints: dict[str, str]) -> dict:
    """What a runtime must do around the graphs, as plain values."""
    settings = vipr.settings.to_dict()
    if settings["flow"].get("weights"):
        settings["flow"]["weights"] = str(settings["flow"]["weights"])
    return {
        "format": "vipr-export-v1",
        "torch": torch.__version__,
        "checkpoints": checkpoints,
        "preprocessing": {
            **settings,
            "apr_steps": "BGR decode; resize shorter side to short_side (cv2.INTER_AREA); RGB; centre crop crop×crop "
                   "(top-left ((H-crop)//2, (W-crop)//2)); /255 → apr_encoder (it normalises itself)",
            "flow_steps": "resize shorter side to flow.short_side (INTER_AREA); RGB; centre crop flow.crop; uint8 RGB → "
                    "backend; zone features: mean u, v over flow.zones × flow.zones area zones, u zones row-major "
                    "then v zones, (2·flow.zones²,) per pair, in flow.units",
        },
        "window": "frames t-1, t, t+1, t+2; apr_heads on the encoder features of t-1, t, t+1; rpr on the pairs "
                  "(t-1,t), (t,t+1), (t+1,t+2); pe → pose of frame t",
        "pe_context": vipr.context,
        "pe_inputs": ("the window's apr_heads and rpr outputs" if vipr.context == 3 else
                      f"the centre frame's apr_heads and rpr outputs of the last {vipr.context} windows, "
                      "stacked in time → pose of the middle window's frame t"),
        "latency_frames": vipr.latency,
        "conventions": "camera-to-world, metres; quaternions (w, x, y, z); Δp in each pair's first camera frame",
        "programs": {name: f"{name}.pt2" for name in names(vipr)},
        **(online_manifest(vipr) if hasattr(vipr, "online") else {}),
    }


def online_manifest(vipr: StreamingViPR) -> dict:
    """How a runtime drives the online PE's programs."""
    return {
        "window": "frame by frame: apr_head on each frame's apr_encoder features; rpr on the zone features of the "
                  "last two pairs (n-2, n-1), (n-1, n), its last output is the step (n-1 → n); pe_step carries the state",
        "pe_inputs": "state (p, q, error, covariance, memory), the APR pose of frame n, the RPR step n-1 → n",
        "pe_start": "at a stream's frame 1 (frame 0 only gives the first flow pair): p = z_p, q = z_q/|z_q|, error = 0, "
                    "covariance = start_covariance (12 × 12, error state [δp, δθ, δb_p, δb_θ], rotations as world-frame left "
                    "perturbations), memory = 0",
        "start_covariance": vipr.online.network.start(torch.zeros(1, 3, device=vipr.device), torch.tensor([[1.0, 0.0, 0.0, 0.0]], device=vipr.device))[3][0]
                            .tolist(),
        "memory_size": vipr.online.network.hidden,
        "lookahead_frames": vipr.latency,
        "latency_frames": vipr.latency,
        "outputs": "pe_step: the new state, then the pose of frame n - lookahead_frames (p, q) and its covariance "
                   "(2, 3, 3): position (world axes, m²) and rotation (rotation vector in the camera frame, rad²)",
    }


def export(vipr: StreamingViPR, out: str | Path, checkpoints: dict[str, str] | None = None) -> dict[str, Path]:
    """Write the four programs and the manifest into ``out``; returns name → path."""
    out = Path(out).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, program in export_programs(vipr).items():
        paths[name] = atomic_write_by(out / f"{name}.pt2",
                                      lambda temporary, program=program: torch.export.save(program, temporary))
    atomic_write_json(out / MANIFEST, manifest(vipr, checkpoints or {}))
    return paths


def load_programs(folder: str | Path) -> dict[str, nn.Module]:
    """The exported programs of ``folder`` (as its manifest lists them) as callable modules."""
    import json

    folder = Path(folder)
    programs = json.loads((folder / MANIFEST).read_text()).get("programs", {name: f"{name}.pt2" for name in NAMES})
    return {name: torch.export.load(folder / file).module() for name, file in programs.items()}
