"""Training throughput per stage on this machine (prints figures, asserts nothing).

    python benchmarks/throughput.py [--quick] [--device cpu|cuda]

APR: training steps of the time-distributed GoogLeNet (3 frames per sample) at the quickstart
crop (64²) and at the paper's 224², on random tensors held in memory (the network's own cost).
RPR: training steps on zone features (3 × 512 per sample). Writes benchmarks/results/throughput.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from vipr.models.apr import APRModule
from vipr.models.rpr import RPRModule


def time_steps(step, warmup: int, repeats: int) -> float:
    """Seconds per call of ``step`` after ``warmup`` calls (median of ``repeats``)."""
    for _ in range(warmup):
        step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def apr_step(model: APRModule, optimizer, batch: dict):
    def step():
        loss, *_ = model._step(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def apr_batch(batch_size: int, crop: int, device: str) -> dict:
    return {
        "images": torch.rand(batch_size, 3, 3, crop, crop, device=device),
        "positions": torch.randn(batch_size, 4, 3, device=device),
        "quaternions": torch.nn.functional.normalize(torch.randn(batch_size, 4, 4, device=device), dim=-1),
        "sequence": ["s"] * batch_size,
        "start": torch.zeros(batch_size, dtype=torch.long, device=device),
    }


def rpr_cache_epochs(root: Path) -> dict:
    """Time two passes of the RPR training loader over ``root`` with an empty flow cache: the
    first computes flow (DIS, medium) and fills the cache, the second only reads it."""
    import tempfile

    from vipr.data.datamodule import PoseDataModule
    from vipr.flow.settings import FlowSettings

    with tempfile.TemporaryDirectory() as cache_dir:
        datamodule = PoseDataModule(root=str(root), image_frames=[], short_side=None, crop=64, batch_size=32,
                                    num_workers=2, cache_dir=cache_dir, flow=FlowSettings(backend="dis"))
        start = time.perf_counter()
        datamodule.setup("fit")
        setup_seconds = time.perf_counter() - start
        loader = datamodule.train_dataloader()
        epochs = []
        for _ in range(2):
            start = time.perf_counter()
            windows = sum(len(batch["sequence"]) for batch in loader)
            epochs.append(time.perf_counter() - start)
    print(f"RPR loader over {root} ({windows} windows, 2 workers): setup (index) {setup_seconds:.2f} s, "
          f"epoch 1 (DIS + cache fill) {epochs[0]:.2f} s, epoch 2 (cache only) {epochs[1]:.2f} s, "
          f"ratio {epochs[0] / epochs[1]:.1f}")
    return {"rpr_setup_s": setup_seconds, "rpr_epoch1_s": epochs[0], "rpr_epoch2_s": epochs[1],
            "cache_speedup": epochs[0] / epochs[1], "rpr_windows": windows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--data", type=Path, default=None,
                        help="a dataset (e.g. data/quickstart) for the RPR epoch-1 vs epoch-2 cache timing")
    args = parser.parse_args()
    repeats = 3 if args.quick else 6
    results = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                          f"{torch.get_num_threads()} torch threads, device {args.device}",
               "torch": torch.__version__}

    for crop, batch_size in ((64, 16), (224, 8 if args.device == "cpu" else 32)):
        model = APRModule().to(args.device).train()
        optimizer = model.configure_optimizers()
        seconds = time_steps(apr_step(model, optimizer, apr_batch(batch_size, crop, args.device)), 1, repeats)
        results[f"apr_train_samples_per_s_{crop}"] = batch_size / seconds
        results[f"apr_train_frames_per_s_{crop}"] = 3 * batch_size / seconds
        print(f"APR train, crop {crop}², batch {batch_size}: {batch_size / seconds:.1f} samples/s "
              f"({3 * batch_size / seconds:.1f} frames/s)")

    model = RPRModule().to(args.device).train()
    optimizer = model.configure_optimizers()
    batch_size = 100
    batch = {"zones": torch.randn(batch_size, 3, 512, device=args.device),
             "positions": torch.randn(batch_size, 4, 3, device=args.device) * 0.1,
             "quaternions": torch.nn.functional.normalize(torch.randn(batch_size, 4, 4, device=args.device), dim=-1)}
    seconds = time_steps(apr_step(model, optimizer, batch), 3, repeats * 5)
    results["rpr_train_samples_per_s"] = batch_size / seconds
    print(f"RPR train from zone features, batch {batch_size}: {batch_size / seconds:.0f} samples/s")

    if args.data is not None:
        results.update(rpr_cache_epochs(args.data))

    out = Path(__file__).parent / "results" / "throughput.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
