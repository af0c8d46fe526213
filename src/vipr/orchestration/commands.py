"""The tool commands: what ``vipr`` does besides LightningCLI's fit, validate, test and predict.

Each command is declared here with jsonargparse (:class:`~vipr.orchestration.parsing.ToolParser`:
one flag style, ``--help`` listing every option, ``--config FILE`` holding any of them) and calls
library code elsewhere; none of them imports torch or Lightning before its options parse, so
``--help`` and a typo answer at once.
"""

from __future__ import annotations

from jsonargparse import ActionYesNo

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from vipr.core.errors import ConfigError
from vipr.orchestration import parsing
from vipr.orchestration.parsing import ToolParser, split_overrides
from vipr.orchestration.ranges import check_options


@dataclass(frozen=True)
class Tool:
    """A command: its summary, how it declares its options, and what it runs with them."""

    summary: str
    declare: Callable[[ToolParser], None]
    run: Callable[..., object]
    # Dotted options the command does not know go to every stage it runs (pipeline, sweep).
    passes_overrides: bool = False


def dataset_options(parser: ToolParser, what: str) -> None:
    parser.add_argument("--dataset.root", type=str | None, default=None,
                        help=f"dataset folder for the ground truth (default: the one {what})")
    parser.add_argument("--dataset.format", type=str, default="7scenes", help="7scenes, cambridge, csv, tum or rosbag")
    parser.add_argument("--dataset.scenes", type=list[str] | None, default=None, help="scenes (sub-folders) to read")


def given_dataset(options) -> dict | None:
    dataset = options.dataset
    return None if dataset.root is None else {"root": dataset.root, "format": dataset.format, "scenes": dataset.scenes}


# -- vipr synth ---------------------------------------------------------------------------------
def declare_synth(parser: ToolParser) -> None:
    from vipr.synth.presets import PRESETS

    parser.add_argument("--preset", type=str, default="quickstart", help=f"one of {', '.join(PRESETS)}")
    parser.add_argument("--out", type=str, required=True, help="output folder (7-Scenes layout, or bags with --format rosbag)")
    parser.add_argument("--seed", type=int, default=0, help="the same seed gives the same bytes")
    parser.add_argument("--width", type=int | None, default=None, help="image width, a multiple of 8")
    parser.add_argument("--height", type=int | None, default=None, help="image height, a multiple of 8")
    parser.add_argument("--frames", type=int | None, default=None, help="frames per sequence (default: the preset's)")
    parser.add_argument("--overwrite", action=ActionYesNo, default=False, help="replace a non-empty --out")
    parser.add_argument("--format", type=Literal["7scenes", "rosbag"], default="7scenes",
                        help="7scenes (image and pose files) or rosbag (ROS 2 MCAP bags and a rosbag.yaml)")


def run_synth(options) -> None:
    from vipr.data.rosbag_export import synth_bags
    from vipr.synth import synth

    path = (synth_bags if options.format == "rosbag" else synth)(
        preset=options.preset, out=options.out, seed=options.seed, width=options.width, height=options.height,
        frames=options.frames, overwrite=options.overwrite)
    print(f"vipr synth: {options.preset} → {path}" + (" (ROS 2 bags, rosbag.yaml)" if options.format == "rosbag" else ""))


# -- vipr report --------------------------------------------------------------------------------
def declare_report(parser: ToolParser) -> None:
    parser.add_argument("runs", nargs="+", type=str,
                        help="stage run folders (metrics.json from `vipr test`) or folders holding them")
    parser.add_argument("--out", type=str | None, default=None,
                        help="where report.json, report.md, plots and trajectories/ go (default: the first run folder)")
    dataset_options(parser, "the runs were tested on")
    from vipr.orchestration.pipeline import report_options

    report_options(parser)


def run_report(options) -> None:
    from vipr.runs.report import build_report, markdown

    out = Path(options.out or options.runs[0])
    result = build_report(options.runs, out, dataset=given_dataset(options), plane=options.plot_plane,
                          recall=options.recall)
    print(markdown(result), end="")
    print(f"written: {out / 'report.json'}, {out / 'report.md'}, {len(result['files'])} plots and trajectory files")


# -- vipr fuse ----------------------------------------------------------------------------------
def declare_fuse(parser: ToolParser) -> None:
    parser.add_argument("--apr", type=str, required=True, help="tested APR run folder (predictions/test.csv, "
                                                               "checkpoints/last.ckpt)")
    parser.add_argument("--rpr", type=str, required=True, help="tested RPR run folder")
    parser.add_argument("--out", type=str, required=True, help="output run folder, e.g. runs/quickstart/fusion_ekf")
    parser.add_argument("--lag", type=str, default="1",
                        help="look-ahead frames: 1 (as ViPR's PE), 0 (causal EKF), all (RTS smoother)")
    parser.add_argument("--noise", type=str | None, default=None,
                        help="a noise model JSON (e.g. another fusion run's metrics.json) instead of estimating it "
                             "on the validation windows")
    parser.add_argument("--device", type=str, default="cpu", help="device for the validation predictions")
    dataset_options(parser, "the APR run was tested on")


def run_fuse(options) -> None:
    from vipr.baselines.fusion import fuse_runs, parse_lag
    from vipr.core.noise import NoiseModel

    lag = parse_lag(options.lag)
    noise = NoiseModel.read(options.noise) if options.noise else None
    metrics = fuse_runs(options.apr, options.rpr, options.out, lag=lag, noise=noise, dataset=given_dataset(options),
                        device=options.device)
    print(f"{metrics['method']}: median position {metrics['position_median_m']:.3f} m, orientation "
          f"{metrics['orientation_median_deg']:.2f}° over {metrics['frames']} frames -> {Path(options.out) / 'metrics.json'}")


# -- vipr export, vipr predict (streaming) ------------------------------------------------------
def stage_checkpoint_options(parser: ToolParser) -> None:
    parser.add_argument("--pe_checkpoint", type=str, required=True, help="the PE stage's checkpoint")
    parser.add_argument("--apr_checkpoint", type=str | None, default=None,
                        help="instead of the APR checkpoint the PE was trained on")
    parser.add_argument("--rpr_checkpoint", type=str | None, default=None,
                        help="instead of the RPR checkpoint the PE was trained on")
    parser.add_argument("--device", type=str, default="cpu", help="cpu, cuda, cuda:1, …")


def declare_export(parser: ToolParser) -> None:
    stage_checkpoint_options(parser)
    parser.add_argument("--out", type=str, required=True, help="folder for the programs and the manifest")
    parser.add_argument("--format", type=Literal["torch", "onnx"], default="torch",
                        help='torch: torch.export .pt2 programs; onnx: .onnx graphs for ONNX Runtime or TensorRT '
                             '(pip install "vipr[onnx]")')


def run_export(options) -> None:
    from vipr.inference.export import MANIFEST, export, export_onnx
    from vipr.inference.online import open_stream

    vipr = open_stream(options.pe_checkpoint, options.apr_checkpoint, options.rpr_checkpoint, device=options.device)
    paths = (export_onnx if options.format == "onnx" else export)(vipr, options.out, vipr.checkpoints)
    print(f"vipr export: {', '.join(str(path) for path in paths.values())} and {Path(options.out) / MANIFEST}")


def declare_predict(parser: ToolParser) -> None:
    parser.description += (" (`vipr predict --config CONFIG …` predicts a dataset split with LightningCLI instead; "
                           "`vipr predict --config CONFIG --help` lists those options.)")
    parser.add_argument("--images", type=str | None, default=None,
                        help="folder of frames in name order (7-Scenes *.color.png, else every .png/.jpg/… file)")
    parser.add_argument("--video", type=str | None, default=None, help="a video file OpenCV can read")
    parser.add_argument("--bag", type=str | None, default=None,
                        help="a ROS 1 or ROS 2 bag (.bag, .mcap, .db3 or a bag folder); with --image_topic")
    parser.add_argument("--image_topic", type=str | None, default=None,
                        help="with --bag: the sensor_msgs/Image or CompressedImage topic to localise")
    stage_checkpoint_options(parser)
    parser.add_argument("--flow_weights", type=str | None, default=None,
                        help="instead of the RPR run's flow weights: a path, an http(s) URL or a RAFT weight name")
    parser.add_argument("--out", action="append", required=True,
                        help="poses.tum (TUM: timestamp x y z qx qy qz qw), poses.csv "
                             "(sequence,frame,x,y,z,qw,qx,qy,qz) or poses.mcap (a ROS 2 bag: /vipr/pose with "
                             "covariance, /vipr/path, /tf); repeat for several")
    parser.add_argument("--pattern", type=str | None, default=None, help="with --images: which files, e.g. '*.jpg'")
    parser.add_argument("--fps", type=float | None, default=None,
                        help="with --images: frame rate for TUM timestamps (default: the frame index in seconds, "
                             "the convention of the report's TUM files)")
    parser.add_argument("--covariance", type=str | None, default=None,
                        help="with the online PE: the covariance CSV (default: <first --out's stem>_covariance.csv)")
    parser.add_argument("--on_bad_frame", type=Literal["stop", "skip"], default="stop",
                        help="an unreadable image file: stop with an error naming it (the poses so far are kept), "
                             "or skip it with a warning")
    parser.add_argument("--sequence", type=str | None, default=None,
                        help="the CSV's sequence column (default: the folder's or video's name)")
    parser.add_argument("--threads", type=int | None, default=None,
                        help="torch intra-op threads (default on a CPU: half the cores, as the encoder and the "
                             "flow thread run side by side)")
    parser.add_argument("--foxglove", action=ActionYesNo, default=False,
                        help="serve the frames, poses, path and tf live to Foxglove on ws://127.0.0.1:PORT "
                             "(pip install 'vipr[live]')")
    parser.add_argument("--foxglove_port", type=int, default=8765, help="with --foxglove: the port (0: any free one)")
    parser.add_argument("--foxglove_wait_s", type=float, default=0.0,
                        help="with --foxglove: wait up to this many seconds for a viewer before the first frame")
    parser.add_argument("--overlap", action=ActionYesNo, default=True,
                        help="run the flow and the window's networks in a second thread beside the encoder "
                             "(--no_overlap: one after the other, with every core for each)")


def run_predict(options) -> None:
    from vipr.inference.predict import predict

    if sum(bool(source) for source in (options.images, options.video, options.bag)) != 1:  # none, several, or ""
        raise ConfigError("vipr predict: give one of --images DIR, --video FILE and --bag BAG (a non-empty path)")
    if options.image_topic and not options.bag:
        raise ConfigError("vipr predict: --image_topic goes with --bag")
    predict(images=options.images, video=options.video, bag=options.bag, image_topic=options.image_topic,
            pe_checkpoint=options.pe_checkpoint,
            apr_checkpoint=options.apr_checkpoint, rpr_checkpoint=options.rpr_checkpoint,
            flow_weights=options.flow_weights, outputs=options.out, pattern=options.pattern, fps=options.fps,
            sequence=options.sequence, device=options.device, on_bad_frame=options.on_bad_frame,
            threads=options.threads, overlap=options.overlap, covariance=options.covariance,
            foxglove_port=options.foxglove_port if options.foxglove else None, foxglove_wait_s=options.foxglove_wait_s)


# -- vipr pipeline, vipr sweep -----------------------------------------------------------------
def declare_pipeline(parser: ToolParser) -> None:
    from vipr.orchestration.pipeline import declare

    declare(parser)


def run_pipeline(options, overrides: list[str]) -> None:
    from vipr.orchestration.pipeline import pipeline_from_options

    pipeline_from_options(options, overrides)


def declare_sweep(parser: ToolParser) -> None:
    from vipr.orchestration.sweep import declare

    declare(parser)


def run_sweep(options, overrides: list[str]) -> None:
    from vipr.orchestration.sweep import sweep_from_options

    sweep_from_options(options, overrides)


# -- vipr fetch ----------------------------------------------------------------------------------
def declare_fetch(parser: ToolParser) -> None:
    from vipr.data.fetch import declare_fetch

    declare_fetch(parser)


def run_fetch(options) -> None:
    from vipr.data.fetch import run_fetch

    run_fetch(options)


TOOLS: dict[str, Tool] = {
    "synth": Tool("generate a synthetic warehouse dataset (7-Scenes layout)", declare_synth, run_synth),
    "fetch": Tool("download and unpack the released 7-Scenes or Cambridge Landmarks", declare_fetch, run_fetch),
    "cache-flow": Tool("fill the flow cache of a stage config ahead of training", lambda parser: None, lambda: None),
    "pipeline": Tool("the main job: data, APR, RPR, PE and baselines, then the report", declare_pipeline,
                     run_pipeline, passes_overrides=True),
    "report": Tool("rebuild the paper's Table 1 from tested run folders", declare_report, run_report),
    "fuse": Tool("classical baseline: EKF + RTS smoother fusing tested APR and RPR runs", declare_fuse, run_fuse),
    "export": Tool("export the APR, RPR and PE networks (torch.export)", declare_export, run_export),
    "sweep": Tool("grid search over config values (local runs or one SLURM job array)", declare_sweep, run_sweep,
                  passes_overrides=True),
}
STREAMING_PREDICT = Tool("streaming ViPR on an image folder, a video or a ROS bag: one pose per frame, 2 frames behind the "
                         "newest", declare_predict, run_predict)


def tool_parser(name: str, tool: Tool) -> ToolParser:
    parser = parsing.tool_parser(f"vipr {name}", tool.summary[:1].upper() + tool.summary[1:] + ".")
    tool.declare(parser)
    return parser


def run_tool(name: str, args: list[str]) -> None:
    """Parse ``args`` with the tool's parser and run it (``vipr cache-flow`` parses a stage config)."""
    if name == "cache-flow":
        from vipr.orchestration.cache_flow import cache_flow

        cache_flow(args)
        return
    tool = STREAMING_PREDICT if name == "predict" else TOOLS[name]
    parser = tool_parser(name, tool)
    own, overrides = split_overrides(parser, args) if tool.passes_overrides else (args, [])
    parsed = parser.parse_args(own)
    check_options(parsed)  # every value in its range before any work (vipr.orchestration.ranges)
    options = parser.instantiate_classes(parsed)
    if tool.passes_overrides:
        tool.run(options, overrides)
    else:
        tool.run(options)


def is_streaming_predict(args: list[str]) -> bool:
    """``vipr predict`` without ``--config`` is streaming ViPR; with one, LightningCLI's predict."""
    return not any(argument in ("-c", "--config") or argument.startswith("--config=") for argument in args)
