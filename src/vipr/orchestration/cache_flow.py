"""``vipr cache-flow --config …``: fill the flow cache ahead of training, with a progress bar.

Takes the same ``--config`` files and overrides as ``vipr fit``, so the cache it fills is exactly
the one that training reads (same backend, weights, preprocessing → same keys).
"""

from __future__ import annotations

from vipr.core.errors import ConfigError

SPLITS = ("train", "validation", "test")


def cache_flow(args: list[str]) -> dict:
    """Fill the flow cache for every frame pair of the train, validation and test splits.

    Returns the cache counters (``hits``, ``misses``, ``corrupt``, index counters), also printed.
    """
    from vipr.orchestration.lightning_cli import run_lightning_cli

    if any(arg in ("-h", "--help") for arg in args):
        print("usage: vipr cache-flow --config CONFIG [--config …] [options of vipr fit]\n\n"
              "Fills the flow cache of the config's dataset.flow for the train, validation and test splits of a "
              "stage that uses zone features (RPR, E2E). Its options are those of `vipr fit`:\n", flush=True)
        run_lightning_cli([*args], run=False)
        return {}
    cli = run_lightning_cli(args, run=False)
    datamodule, model = cli.datamodule, cli.model
    if not getattr(getattr(model, "inputs", None), "zones", False) or not hasattr(datamodule, "fill_flow_cache"):
        raise ConfigError(f"cache-flow: the config's stage ({getattr(model, 'stage', type(model).__name__)}) uses no "
                          "zone features; give an RPR or E2E config, e.g. configs/rpr_quickstart.yaml")
    datamodule.trainer = cli.trainer
    datamodule.image_frames, datamodule.zones = [], True
    datamodule.setup("fit")
    datamodule.setup("test")
    counters = datamodule.fill_flow_cache(list(SPLITS), device=cli.trainer.strategy.root_device)
    datamodule.flow_cache.clean()
    print(f"flow cache {datamodule.flow_cache.root}: {counters['hits']} pairs already cached, "
          f"{counters['misses']} computed, {counters['corrupt']} corrupt entries replaced")
    return counters
