"""Per-frame latency of streaming ViPR against the naive per-window cost (prints figures, asserts nothing).

    python benchmarks/latency.py [--quick] [--device cpu|cuda] [--size quickstart|paper] [--threads N]
                                 [--data data/quickstart] [--pe-checkpoint runs/…/pe/checkpoints/last.ckpt]

Frames: the test sequences of ``--data`` decoded into memory (BGR, as OpenCV reads a camera), so
no file decoding is timed. For every frame, in turn and in the same loop (so that a busy shared
machine slows all three alike):

* ``per_frame_ms``: :meth:`StreamingViPR.push` — resize, crop, one encoder forward, one flow
  (previous, new), zone features, the three APR heads, the RPR LSTMs and the PE;
* ``encoder_ms`` + ``flow_ms``: one GoogLeNet encoder forward on a prepared frame and one flow
  on a prepared pair, alone;
* ``naive_per_window_ms``: :class:`WindowViPR` — three encoder forwards, three flows, RPR, PE.

``streaming_ratio`` = per_frame_ms ÷ (encoder_ms + flow_ms) (goal ≤ 1.15), medians over frames.
Without ``--pe-checkpoint`` the networks are untrained modules of the configured sizes (timing
needs no trained weights): ``quickstart`` = APR crop 64² from 72-pixel short sides, DIS medium on
whole 160×120 frames (configs/*_quickstart.yaml); ``paper`` = crop 224² from 256, FlowNet2-S
(random weights) on 224² crops. Writes benchmarks/results/latency[_paper|_trained][_cuda][_no_overlap].json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch

from vipr.data.readers import read_sequences
from vipr.flow.factory import build_flow_backend
from vipr.flow.settings import FlowSettings
from vipr.inference import InputSettings, StreamingViPR
from vipr.inference.frames import decode_bgr
from vipr.inference.window import WindowViPR
from vipr.stages.apr import APRModule
from vipr.stages.rpr import RPRModule

SIZES = {
    "quickstart": InputSettings(short_side=72, crop=64, flow=FlowSettings(backend="dis", options={"preset": "medium"})),
    "paper": InputSettings(short_side=256, crop=224, flow=FlowSettings(backend="flownet2s", options={"random_weights": True},
                                                                       short_side=256, crop=224)),
}


def untrained(settings: InputSettings, device: str, overlap: bool) -> StreamingViPR:
    from vipr.stages.pe import PEModule

    torch.manual_seed(0)
    pe = PEModule()
    return StreamingViPR(APRModule().eval(), RPRModule().eval(), pe.eval(), settings, device=device, overlap=overlap,
                         flow_backend=build_flow_backend(settings.flow.backend, settings.flow.weights,
                                                         **settings.flow.options))


class Timer:
    """Wall time of a call, with CUDA synchronised before and after (kernels run asynchronously)."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"
        self.times: dict[str, list[float]] = {}

    def __call__(self, name: str, function, *args):
        if self.cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        result = function(*args)
        if self.cuda:
            torch.cuda.synchronize()
        self.times.setdefault(name, []).append(time.perf_counter() - start)
        return result

    def median_ms(self, name: str, skip: int) -> float:
        return 1000.0 * statistics.median(self.times[name][skip:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 frames instead of 150")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--size", choices=sorted(SIZES), default="quickstart")
    parser.add_argument("--data", type=Path, default=Path("data/quickstart"), help="frames: its test sequences")
    parser.add_argument("--pe-checkpoint", help="time trained stages instead (sizes from their checkpoints)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--no-overlap", action="store_true",
                        help="run the flow and the window's heads/RPR/PE after the encoder, not beside it")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.data.is_dir():
        # As the pipeline does: the quickstart frames are generated when they are missing.
        from vipr.synth import synth

        print(f"generating the quickstart data in {args.data}", flush=True)
        synth(preset="quickstart", out=str(args.data), progress=False)
    count = args.frames or (40 if args.quick else 150)
    paths = [path for sequence in read_sequences(args.data, "7scenes", "test") for path in sequence.images][:count]
    frames = [decode_bgr(path) for path in paths]

    device = torch.device(args.device)
    overlap = not args.no_overlap
    vipr = (StreamingViPR.from_checkpoints(args.pe_checkpoint, device=device, overlap=overlap) if args.pe_checkpoint
            else untrained(SIZES[args.size], args.device, overlap))
    settings = vipr.settings
    window = WindowViPR(*vipr.modules, settings, vipr.flow_backend, device=device)
    timer = Timer(device)
    vipr.reset()
    with torch.inference_mode():
        for index, bgr in enumerate(frames):
            timer("per_frame", vipr.push, bgr)
            image = vipr.encoder_input(bgr)
            timer("encoder", vipr.encoder, image)
            if index >= 1:
                first, second = vipr.flow_input(frames[index - 1]), vipr.flow_input(bgr)
                timer("flow", vipr.flow_backend, first, second)
            if index >= 3:
                timer("heads_rpr_pe", vipr.estimate)
                features, zones = torch.stack(list(vipr.features))[None], torch.stack(list(vipr.zones))[None]
                p, q = timer("heads", vipr.heads, features)
                dp, dq = timer("rpr", vipr.rpr, zones)
                timer("pe", vipr.pe, p, q, dp, dq)
                timer("naive_window", window.estimate, frames[index - 3:index + 1])
    skip = 5  # warm-up: allocator, OpenCV's first DIS call, cuDNN autotuning
    per_frame = timer.median_ms("per_frame", skip)
    encoder, flow = timer.median_ms("encoder", skip), timer.median_ms("flow", skip)
    naive = timer.median_ms("naive_window", skip)
    results = {
        "machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"{torch.get_num_threads()} torch threads, device {args.device}"
                   + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
        "torch": torch.__version__,
        "load_average": os.getloadavg(),
        "size": "checkpoints" if args.pe_checkpoint else args.size,
        "weights": args.pe_checkpoint or "untrained (random) modules of the configured sizes",
        "settings": settings.to_dict(),
        "frames": len(frames),
        "overlap": overlap,
        "per_frame_ms": per_frame,
        "encoder_ms": encoder,
        "flow_ms": flow,
        "heads_rpr_pe_ms": timer.median_ms("heads_rpr_pe", skip),
        "heads_ms": timer.median_ms("heads", skip),
        "rpr_ms": timer.median_ms("rpr", skip),
        "pe_ms": timer.median_ms("pe", skip),
        "naive_per_window_ms": naive,
        "streaming_ratio": per_frame / (encoder + flow),
        "naive_over_streaming": naive / per_frame,
        "latency_frames": 2,
    }
    print(f"{results['machine']}, load average {results['load_average'][0]:.2f}; {args.size if not args.pe_checkpoint else 'trained'}: "
          f"APR crop {settings.crop}², flow {settings.flow.backend} {settings.flow.options}, {len(frames)} frames, "
          f"overlap {'on' if overlap else 'off'}")
    print(f"streaming per frame {per_frame:.2f} ms  (encoder {encoder:.2f} ms + flow {flow:.2f} ms = {encoder + flow:.2f} ms; "
          f"heads+RPR+PE {results['heads_rpr_pe_ms']:.2f} ms: heads {results['heads_ms']:.2f}, RPR {results['rpr_ms']:.2f}, "
          f"PE {results['pe_ms']:.2f})")
    print(f"naive per window    {naive:.2f} ms  ({naive / per_frame:.2f}× streaming)")
    print(f"streaming_ratio     {results['streaming_ratio']:.3f}  (goal ≤ 1.15); pose of frame t output when t+2 arrives")
    name = "latency_trained" if args.pe_checkpoint else "latency" if args.size == "quickstart" else f"latency_{args.size}"
    if device.type == "cuda":
        name += "_cuda"
    if not overlap:
        name += "_no_overlap"
    out = Path(__file__).parent / "results" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
