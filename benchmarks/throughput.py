"""Training throughput per stage on this machine (prints figures, asserts nothing).

    python benchmarks/throughput.py [--quick] [--device cpu|cuda] [--data data/quickstart]

APR: training steps of the time-distributed GoogLeNet (3 frames per sample) at the quickstart
crop (64²) and at the paper's 224², on random tensors held in memory (the network's own cost).
RPR: training steps on zone features (3 × 512 per sample). PE: training steps of the PEModule
on cached stage predictions (p, q, Δp, Δq of 3 frames, built in memory).
With ``--data`` (default data/quickstart when it exists):

* ``pipeline_efficiency``: APR training samples/s through the real PoseDataModule loader
  (frames copied out of the frame cache, by the loader's workers or, with the default
  ``cached_workers: auto`` on a CPU, in the training process; augmentation on the device) ÷
  samples/s of the same steps on the same final tensors held in memory (goal ≥ 0.9), in
  alternating rounds, with where the rest of the time went; both loops follow one untimed
  warm-up step of the model. The frame cache is filled in the DataModule's set-up, before the
  first epoch (``pipeline_setup_s``, not in the timed loop), so the figure holds for every epoch
  of a run. ``pipeline_efficiency_no_frame_cache`` is the same measurement with ``frame_cache:
  false`` (workers decode and resize every frame every epoch: what ``pipeline_efficiency``
  measured before the frame cache), ``pipeline_efficiency_cached_workers`` with the frame cache
  read by ``--workers`` worker processes (``cached_workers`` set to that number);
* ``cache_speedup``: the RPR loader's epoch 1 (DIS flow, cache filled) ÷ epoch 2 (cache only),
  one loader with persistent workers, as a run's first two epochs (goal ≥ 20);
  ``rpr_later_run_epoch_s``: an epoch of a new DataModule on the filled cache (a later run or
  stage: zone features from the consolidated pack, in memory).

Writes benchmarks/results/throughput.json (throughput_cuda.json with --device cuda).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import torch

from vipr.stages.apr import APRModule
from vipr.stages.rpr import RPRModule


def synchronize(device: str) -> None:
    """Wait for queued CUDA kernels, so that a wall-clock reading covers the work."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def time_steps(step, warmup: int, repeats: int, device: str = "cpu") -> float:
    """Seconds per call of ``step`` after ``warmup`` calls (median of ``repeats``)."""
    for _ in range(warmup):
        step()
    times = []
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        step()
        synchronize(device)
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


def pe_batch(batch_size: int, device: str) -> dict:
    """PEModule inputs as its training step takes them from the cached stage predictions."""
    unit = lambda *shape: torch.nn.functional.normalize(torch.randn(*shape, device=device), dim=-1)  # noqa: E731
    return {"p": 5.0 + torch.randn(batch_size, 3, 3, device=device), "q": unit(batch_size, 3, 4),
            "dp": 0.1 * torch.randn(batch_size, 3, 3, device=device), "dq": unit(batch_size, 3, 4),
            "positions": 5.0 + torch.randn(batch_size, 3, device=device), "quaternions": unit(batch_size, 4)}


def pe_step(model, optimizer, batch: dict):
    from vipr.core.geometry import pose_loss

    def step():
        p_hat, q_hat = model.estimate(batch["p"], batch["q"], batch["dp"], batch["dq"])
        loss = pose_loss(p_hat, q_hat, batch["positions"], batch["quaternions"], alpha=1.0, beta=1.0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def apr_pipeline(root: Path, device: str, batches: int, num_workers: int, frame_cache: bool = True,
                 rounds: int = 3, cached_workers: int | str = "auto") -> dict:
    """APR training steps through the real PoseDataModule loader against the same steps on the same
    final (augmented) tensors held in memory, in ``rounds`` rounds of ``batches`` batches (within
    one epoch); 72-pixel frames, 64² crops, batch 16. Keys end in ``_no_frame_cache`` without the
    frame cache, in ``_cached_workers`` with ``cached_workers`` set to a number."""
    import tempfile

    from vipr.data.datamodule import PoseDataModule
    from vipr.data.settings import DatasetSettings

    with tempfile.TemporaryDirectory() as cache_dir:
        dataset = DatasetSettings(root=str(root), short_side=72, crop=64, num_workers=num_workers, cache_dir=cache_dir,
                                  frame_cache=frame_cache, cached_workers=cached_workers)
        datamodule = PoseDataModule(dataset, batch_size=16, image_frames=[0, 1, 2])
        start = time.perf_counter()
        datamodule.setup("fit")  # with the frame cache: every training frame decoded into it here
        setup_seconds = time.perf_counter() - start
        model = APRModule().to(device).train()
        optimizer = model.configure_optimizers()
        waits, augments, steps = [], [], []
        real = memory = 0.0
        samples = 0
        loader = datamodule.train_dataloader()
        workers = loader.num_workers
        loader = iter(loader)
        # Worker start-up is paid once per run (persistent workers), not per batch; so is a fresh
        # model's first step (allocations, the optimiser's state), which the in-memory loop below
        # would not pay: one untimed step on the first batch.
        first = {key: value.to(device) if torch.is_tensor(value) else value for key, value in next(loader).items()}
        first["images"] = datamodule.augmentation(first["images"], train=True)
        apr_step(model, optimizer, first)()
        # Rounds of `batches` loader steps, each followed by the same steps on its batches in
        # memory: a drift of the machine's speed during the run (other load, clocks) then falls on
        # both sides alike instead of on whichever loop ran second.
        for _ in range(rounds):
            held = []
            synchronize(device)
            start = time.perf_counter()
            for _ in range(batches):
                tick = time.perf_counter()
                batch = next(loader)
                batch = {key: value.to(device) if torch.is_tensor(value) else value for key, value in batch.items()}
                tock = time.perf_counter()
                # What PoseDataModule.on_after_batch_transfer does during training.
                batch["images"] = datamodule.augmentation(batch["images"], train=True)
                synchronize(device)
                augmented = time.perf_counter()
                apr_step(model, optimizer, batch)()
                synchronize(device)
                waits.append(tock - tick)
                augments.append(augmented - tock)
                steps.append(time.perf_counter() - augmented)
                held.append(batch)
            real += time.perf_counter() - start
            samples += sum(len(batch["sequence"]) for batch in held)
            synchronize(device)
            start = time.perf_counter()
            for batch in held:
                apr_step(model, optimizer, batch)()
            synchronize(device)
            memory += time.perf_counter() - start
        del loader  # its workers end here, not at interpreter exit
    total = rounds * batches
    result = {
        "apr_loader_samples_per_s": samples / real,
        "apr_memory_samples_per_s": samples / memory,
        "pipeline_efficiency": memory / real,
        "pipeline_loader_wait_s_per_batch": sum(waits) / total,
        "pipeline_augmentation_s_per_batch": sum(augments) / total,
        "pipeline_step_s_per_batch": sum(steps) / total,
        "pipeline_memory_step_s_per_batch": memory / total,
        "pipeline_setup_s": setup_seconds,
        "pipeline_batches": total,
        "pipeline_rounds": rounds,
        "pipeline_workers": num_workers,
        "pipeline_loader_workers": workers,
    }
    label = "frame cache" if frame_cache else "no frame cache: decoding every epoch"
    print(f"APR through the PoseDataModule over {root} ({label}; crop 64², batch 16, num_workers {num_workers}, "
          f"cached_workers {cached_workers}: {workers} loader workers, "
          f"{rounds} rounds of {batches} batches): setup {setup_seconds:.2f} s, {result['apr_loader_samples_per_s']:.1f} samples/s vs "
          f"{result['apr_memory_samples_per_s']:.1f} in memory, pipeline_efficiency {result['pipeline_efficiency']:.2f}"
          f"{' (goal ≥ 0.9)' if frame_cache and cached_workers == 'auto' else ''} (per batch: waiting for the loader "
          f"{1000 * result['pipeline_loader_wait_s_per_batch']:.0f} ms, augmentation "
          f"{1000 * result['pipeline_augmentation_s_per_batch']:.0f} ms, step {1000 * result['pipeline_step_s_per_batch']:.0f} ms, "
          f"in memory {1000 * result['pipeline_memory_step_s_per_batch']:.0f} ms)")
    if not frame_cache:
        suffix = "_no_frame_cache"
    elif cached_workers != "auto":
        suffix = "_cached_workers"
    else:
        suffix = ""
    return {f"{key}{suffix}": value for key, value in result.items()}


def rpr_cache_epochs(root: Path) -> dict:
    """Time two passes of the RPR training loader over ``root`` with an empty flow cache: the
    first computes flow (DIS, medium) and fills the cache, the second only reads it."""
    import tempfile

    from vipr.data.datamodule import PoseDataModule
    from vipr.data.settings import DatasetSettings
    from vipr.flow.settings import FlowSettings

    with tempfile.TemporaryDirectory() as cache_dir:
        dataset = DatasetSettings(root=str(root), short_side=None, crop=64, num_workers=2, cache_dir=cache_dir,
                                  flow=FlowSettings(backend="dis"))
        datamodule = PoseDataModule(dataset, batch_size=32, image_frames=[], zones=True)
        start = time.perf_counter()
        datamodule.setup("fit")
        setup_seconds = time.perf_counter() - start
        loader = datamodule.train_dataloader()
        epochs = []
        for _ in range(2):
            start = time.perf_counter()
            windows = sum(len(batch["sequence"]) for batch in loader)
            epochs.append(time.perf_counter() - start)
        del loader
        # A later run or stage on the filled cache: set-up (index, pack written and read), one epoch.
        later = PoseDataModule(dataset, batch_size=32, image_frames=[], zones=True)
        start = time.perf_counter()
        later.setup("fit")
        loader = later.train_dataloader()
        later_setup = time.perf_counter() - start
        start = time.perf_counter()
        sum(len(batch["sequence"]) for batch in loader)
        later_epoch = time.perf_counter() - start
        del loader
    print(f"RPR loader over {root} ({windows} windows, 2 workers): setup (index) {setup_seconds:.2f} s, "
          f"epoch 1 (DIS + cache fill) {epochs[0]:.2f} s, epoch 2 (cache only) {epochs[1]:.2f} s, "
          f"cache_speedup {epochs[0] / epochs[1]:.1f} (goal ≥ 20); a later run: setup and pack {later_setup:.2f} s, "
          f"epoch {later_epoch:.2f} s")
    return {"rpr_setup_s": setup_seconds, "rpr_epoch1_s": epochs[0], "rpr_epoch2_s": epochs[1],
            "cache_speedup": epochs[0] / epochs[1], "rpr_windows": windows,
            "rpr_later_run_setup_s": later_setup, "rpr_later_run_epoch_s": later_epoch}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--data", type=Path, default=Path("data/quickstart"),
                        help="a dataset (default data/quickstart, generated when missing) for pipeline_efficiency "
                             "and the RPR epoch-1 vs epoch-2 cache timing")
    parser.add_argument("--workers", type=int, default=2, help="DataLoader workers for pipeline_efficiency")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.data.is_dir():
        from vipr.synth import synth

        print(f"generating the quickstart data in {args.data}", flush=True)
        synth(preset="quickstart", out=str(args.data), progress=False)
    repeats = 3 if args.quick else 6
    device = torch.device(args.device)
    results = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                          f"{torch.get_num_threads()} torch threads, device {args.device}"
                          + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
               "torch": torch.__version__, "load_average": os.getloadavg(), "quick": args.quick}
    print(f"{results['machine']}, load average {results['load_average'][0]:.2f}")

    for crop, batch_size in ((64, 16), (224, 8 if args.device == "cpu" else 32)):
        model = APRModule().to(args.device).train()
        optimizer = model.configure_optimizers()
        seconds = time_steps(apr_step(model, optimizer, apr_batch(batch_size, crop, args.device)), 1, repeats,
                             args.device)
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
    seconds = time_steps(apr_step(model, optimizer, batch), 3, repeats * 5, args.device)
    results["rpr_train_samples_per_s"] = batch_size / seconds
    print(f"RPR train from zone features, batch {batch_size}: {batch_size / seconds:.0f} samples/s")

    from vipr.stages.pe import PEModule

    # The PE's inputs (the APR's and RPR's predictions) come from its DataModule; here they are in memory.
    model = PEModule().to(args.device).train()
    optimizer = model.configure_optimizers()
    seconds = time_steps(pe_step(model, optimizer, pe_batch(batch_size, args.device)), 3, repeats * 5, args.device)
    results["pe_train_samples_per_s"] = batch_size / seconds
    print(f"PE train from cached predictions (3 × 14 per sample), batch {batch_size}: {batch_size / seconds:.0f} samples/s")

    if args.data is not None:
        # Within one epoch of the quickstart data (74 batches of 16), the first one untimed.
        rounds, batches = (3, 6) if args.quick else (4, 12)
        results.update(apr_pipeline(args.data, args.device, batches, args.workers, frame_cache=False, rounds=rounds))
        results.update(apr_pipeline(args.data, args.device, batches, args.workers, rounds=rounds))
        # The frame cache's frames through worker processes all the same (how it ran before
        # cached_workers; what a loader on an accelerator does).
        results.update(apr_pipeline(args.data, args.device, batches, args.workers, rounds=rounds,
                                    cached_workers=args.workers))
        results.update(rpr_cache_epochs(args.data))

    name = "throughput_cuda" if device.type == "cuda" else "throughput"
    out = Path(__file__).parent / "results" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
