"""Per-frame latency of streaming ViPR against the naive per-window cost (prints figures, asserts nothing).

    python benchmarks/latency.py [--quick] [--device cpu|cuda] [--size quickstart|paper] [--threads N]
                                 [--frames N] [--no-overlap] [--data DIR] [--pe-checkpoint CKPT] [--online]

The networks and the input preparation are those of a shipped pipeline config, read through
vipr's own parsers (so the figures follow the configs): ``quickstart`` = configs/quickstart.yaml
(its stage plan's APR, RPR and PE configs and its dataset section), ``paper`` =
configs/industry3.yaml (the paper's settings). The modules are untrained (timing needs no
trained weights): the APR without its ImageNet weights, a network flow backend with random
weights. ``--pe-checkpoint`` times trained stages instead (settings from their checkpoints).

Frames: the test sequences of the quickstart data (the quickstart pipeline's dataset root, or
``--data``; generated with its ``vipr synth`` preset when missing) decoded into memory (BGR, as
OpenCV reads a camera), so no file decoding is timed. For every frame, in turn and in the same
loop (so that a busy shared machine slows all of them alike):

* ``per_frame_ms``: :meth:`StreamingViPR.push` — resize, crop, one encoder forward, one flow
  (previous, new), zone features, the APR heads and RPR the PE reads, and the PE;
* ``encoder_ms`` + ``flow_ms``: one encoder forward on a prepared frame and one flow on a
  prepared pair, alone;
* ``heads_rpr_ms``, ``pe_ms``: :meth:`StreamingViPR.predictions` and the PE on the buffers, alone;
* ``naive_per_window_ms``: the window's APR and RPR recomputed from its four frames
  (:meth:`WindowViPR.predictions`: three encoder forwards, three flows) plus ``pe_ms``.

``--online`` times the online PE instead (the quickstart plan's ``pe_online`` stage,
:class:`~vipr.inference.online.StreamingOnlinePE`; also chosen by an online PE's ``--pe-checkpoint``):
a push is one encoder forward beside the flow, the RPR over the last two pairs and the PE step's
prediction (with overlap), then frame n's APR head and the step's update (``heads_rpr_ms``,
``pe_ms``: the head, the RPR and the whole step alone); it has no window to recompute.

Only frames at which a pose comes out are timed (the PE runs there), after five warm-up frames;
figures are medians. ``streaming_ratio`` = per_frame_ms ÷ (encoder_ms + flow_ms) (goal ≤ 1.15).
Writes benchmarks/results/latency[_paper|_trained][_online][_cuda][_no_overlap].json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch

from vipr.core.files import atomic_write_text
from vipr.core.images import decode_bgr
from vipr.data.readers import read_sequences
from vipr.flow.factory import default_backend_name
from vipr.data.records import CENTRE
from vipr.inference import InputSettings, StreamingViPR
from vipr.inference.online import StreamingOnlinePE, open_stream
from vipr.inference.streaming import streaming_threads
from vipr.inference.window import WindowViPR
from vipr.methods import get as method_of
from vipr.orchestration.commands import TOOLS, tool_parser
from vipr.orchestration.lightning_cli import run_lightning_cli
from vipr.orchestration.pipeline import dataset_yaml
from vipr.orchestration.plan import read_plan

CONFIGS = Path(__file__).parents[1] / "configs"
PIPELINES = {"quickstart": CONFIGS / "quickstart.yaml", "paper": CONFIGS / "industry3.yaml"}
# Frames come from the quickstart data at both sizes (resized and cropped by each size's settings).
FRAMES_FROM = "quickstart"
# Untrained: no ImageNet weights to fetch (and so no smaller learning rate for them).
UNTRAINED = {"apr": ["--model.init_args.pretrained_backbone", "null", "--model.init_args.backbone_learning_rate", "null"]}
SKIP = 5  # warm-up frames: allocator, OpenCV's first DIS call, cuDNN autotuning


def pipeline_options(path: Path):
    """A pipeline config parsed as ``vipr pipeline --config`` parses it (dataset section, stage plan, preset)."""
    parser = tool_parser("pipeline", TOOLS["pipeline"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # jsonargparse's, about vipr's parser, not the timing
        return parser.instantiate_classes(parser.parse_args(["--config", str(path)]))


def stage_module(stage: str, plan, arguments: list[str], dataset):
    """The (untrained) model of a stage plan, instantiated by vipr's LightningCLI like ``vipr fit``,
    with the pipeline's dataset section as the pipeline gives it to its stages (recipes name none)."""
    configs = [argument for config in plan.configs for argument in ("--config", str(config))]
    with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
        # This script's own command line is not LightningCLI's: it is given its arguments.
        warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
        warnings.simplefilter("ignore", DeprecationWarning)
        section = Path(folder) / "dataset.yaml"
        section.write_text(dataset_yaml(dataset))
        # A PE's data module names the runs it reads; untrained timing reads none of them.
        method = method_of(stage)
        inputs = [argument for source in method.built_on if method.checkpoints
                  for argument in (f"--{method.checkpoints}.init_args.{source}_checkpoint", str(Path(folder) / source))]
        cli = run_lightning_cli([*configs, "--dataset", str(section), "--config", str(CONFIGS / "overlays" / "cpu.yaml"),
                                 *inputs, *plan.arguments, *arguments, "--trainer.default_root_dir", folder], run=False)
    return cli.model.eval()


def untrained(size: str, device: str, overlap: bool, online: bool = False) -> StreamingViPR:
    """StreamingViPR (or with ``online`` StreamingOnlinePE) with untrained modules of the configured
    sizes of ``PIPELINES[size]``."""
    options = pipeline_options(PIPELINES[size])
    plans = read_plan(options.stages)
    for name in ("lightning.pytorch", "lightning.fabric"):  # the Trainer's start-up lines, "Seed set to"
        logging.getLogger(name).setLevel(logging.WARNING)
    torch.manual_seed(0)
    pe_stage = "pe_online" if online else "pe"
    if pe_stage not in plans:
        raise SystemExit(f"{PIPELINES[size]}: its stage plan has no {pe_stage} stage")
    apr, rpr, pe = (stage_module(stage, plans[stage], UNTRAINED.get(stage, []), options.dataset)
                    for stage in ("apr", "rpr", pe_stage))
    dataset = options.dataset
    flow = dataset.flow
    if (flow.backend or default_backend_name(flow.weights)) != "dis":
        flow = dataclasses.replace(flow, weights=None, options={**flow.options, "random_weights": True})
    settings = InputSettings(dataset.short_side, dataset.crop, flow)
    return (StreamingOnlinePE if online else StreamingViPR)(apr, rpr, pe, settings, device=device, overlap=overlap)


class Timer:
    """Wall time of a call, with CUDA synchronised before and after (kernels run asynchronously).

    Calls while ``recording`` is False run untimed (warm-up, and frames before the first pose).
    """

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"
        self.recording = False
        self.times: dict[str, list[float]] = {}

    def __call__(self, name: str, function, *args):
        if not self.recording:
            return function(*args)
        if self.cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        result = function(*args)
        if self.cuda:
            torch.cuda.synchronize()
        self.times.setdefault(name, []).append(time.perf_counter() - start)
        return result

    def median_ms(self, name: str) -> float:
        return 1000.0 * statistics.median(self.times[name])


def quickstart_frames(data: Path | None, count: int):
    """The first ``count`` test frames of the quickstart data (BGR), generating the data if missing."""
    options = pipeline_options(PIPELINES[FRAMES_FROM])
    root = data or Path(options.dataset.root)
    if not root.is_dir():
        # As the pipeline does: the quickstart frames are generated when they are missing.
        from vipr.synth import synth

        print(f"generating the {options.preset} data in {root}", flush=True)
        synth(preset=options.preset, out=str(root), progress=False)
    sequences = read_sequences(root, options.dataset.format, "test")
    return [decode_bgr(path) for sequence in sequences for path in sequence.images][:count]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 timed frames instead of 150")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--size", choices=sorted(PIPELINES), default="quickstart",
                        help="the pipeline config whose settings are timed")
    parser.add_argument("--data", type=Path, default=None,
                        help="frames: its test sequences (default: the quickstart pipeline's dataset root)")
    parser.add_argument("--pe-checkpoint", help="time trained stages instead (sizes from their checkpoints)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch intra-op threads (default: vipr predict's, streaming_threads: half the cores "
                             "with overlap on a CPU)")
    parser.add_argument("--frames", type=int, default=None, help="timed frames (after the first pose and warm-up)")
    parser.add_argument("--online", action="store_true", help="time the online PE (the plan's pe_online stage)")
    parser.add_argument("--no-overlap", action="store_true",
                        help="run the flow and the window's heads/RPR/PE after the encoder, not beside it")
    args = parser.parse_args()
    load_start = os.getloadavg()
    device = torch.device(args.device)
    overlap = not args.no_overlap
    torch.set_num_threads(args.threads or streaming_threads(device, overlap))
    vipr = (open_stream(args.pe_checkpoint, device=device, overlap=overlap) if args.pe_checkpoint
            else untrained(args.size, args.device, overlap, args.online))
    online = isinstance(vipr, StreamingOnlinePE)
    # The first pose comes with the 4th frame, or with the K-th window for a PE context K > 3; the
    # online PE's with frame 1 + its look-ahead.
    first_pose = 1 + vipr.latency if online else 3 + (vipr.context - 1 if vipr.context > 3 else 0)
    timed = args.frames or (40 if args.quick else 150)
    frames = quickstart_frames(args.data, first_pose + SKIP + timed)
    settings = vipr.settings
    window = None if online else WindowViPR(*vipr.modules, settings, vipr.flow_backend, device=device)
    timer = Timer(device)
    vipr.reset()
    with torch.inference_mode():
        for index, bgr in enumerate(frames):
            timer.recording = index >= first_pose + SKIP
            pose = timer("per_frame", vipr.push, bgr)
            if timer.recording and pose is None:
                raise RuntimeError(f"frame {index}: no pose from the streaming path once the window was full")
            features = timer("encoder", vipr.encoder, vipr.encoder_input(bgr))
            if index >= 1:
                timer("flow", vipr.flow_backend, vipr.flow_input(frames[index - 1]), vipr.flow_input(bgr))
            if online and index >= 2:
                # Frame n's head and the RPR over the last two pairs, then the step, on what push left.
                z_p, z_q = timer("heads_rpr_head", vipr.heads.frame, features, CENTRE)
                dp, dq = timer("heads_rpr_rpr", vipr.rpr, torch.stack(tuple(vipr.zones)[-2:])[None])
                timer("pe", vipr.online.streaming_step, vipr.state, z_p, z_q, dp[:, -1], dq[:, -1])
            elif not online and index >= 3:
                # The window's work again on the buffers push left (same shapes, no state changed).
                predictions = timer("heads_rpr", vipr.predictions)
                if vipr.context == 3 or len(vipr.track) == vipr.context:
                    timer("pe", vipr.pe, *(predictions if vipr.context == 3 else vipr.context_inputs()))
                timer("naive_window", window.predictions, frames[index - 3:index + 1])
    vipr.close()
    per_frame = timer.median_ms("per_frame")
    encoder, flow = timer.median_ms("encoder"), timer.median_ms("flow")
    pe = timer.median_ms("pe")
    if online:
        heads_rpr, naive = timer.median_ms("heads_rpr_head") + timer.median_ms("heads_rpr_rpr"), None
    else:
        heads_rpr, naive = timer.median_ms("heads_rpr"), timer.median_ms("naive_window") + pe
    apr = vipr.modules[0]
    results = {
        "machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"{torch.get_num_threads()} torch threads, device {args.device}"
                   + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
        "torch": torch.__version__,
        "load_average": load_start,
        "load_average_end": os.getloadavg(),
        "size": "checkpoints" if args.pe_checkpoint else args.size,
        "config": args.pe_checkpoint or str(PIPELINES[args.size].relative_to(CONFIGS.parent)),
        "weights": args.pe_checkpoint or "untrained (random) modules of the configured sizes",
        "apr_backbone": apr.hparams.get("backbone"),
        "pe": "online" if online else "window",
        "pe_context": None if online else vipr.context,
        "settings": settings.to_dict(),
        "frames": len(timer.times["per_frame"]),
        "overlap": overlap,
        "per_frame_ms": per_frame,
        "encoder_ms": encoder,
        "flow_ms": flow,
        "heads_rpr_ms": heads_rpr,
        "pe_ms": pe,
        "naive_per_window_ms": naive,
        "streaming_ratio": per_frame / (encoder + flow),
        "naive_over_streaming": None if naive is None else naive / per_frame,
        "latency_frames": vipr.latency,
    }
    image = f"crop {settings.crop}²" if settings.crop else f"short side {settings.short_side}, whole frames"
    print(f"{results['machine']}, load average {load_start[0]:.2f} (end {results['load_average_end'][0]:.2f}); "
          f"{results['config']}: APR {results['apr_backbone']} {image}, flow {settings.flow.backend} "
          f"{settings.flow.options}, PE {'online' if online else f'context {vipr.context}'}, {results['frames']} frames, "
          f"overlap {'on' if overlap else 'off'}")
    print(f"streaming per frame {per_frame:.2f} ms  (encoder {encoder:.2f} ms + flow {flow:.2f} ms = "
          f"{encoder + flow:.2f} ms; heads+RPR {heads_rpr:.2f} ms, PE {pe:.2f} ms)")
    if naive is not None:
        print(f"naive per window    {naive:.2f} ms  ({naive / per_frame:.2f}× streaming)")
    print(f"streaming_ratio     {results['streaming_ratio']:.3f}  (goal ≤ 1.15); pose of frame t output when "
          f"t+{vipr.latency} arrives")
    name = "latency_trained" if args.pe_checkpoint else "latency" if args.size == "quickstart" else f"latency_{args.size}"
    if online:
        name += "_online"
    if device.type == "cuda":
        name += "_cuda"
    if not overlap:
        name += "_no_overlap"
    out = Path(__file__).parent / "results" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    atomic_write_text(out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
