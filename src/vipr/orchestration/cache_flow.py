"""``vipr cache-flow --config …``: fill the flow cache ahead of training, with a progress bar.

Takes the same ``--config`` files and ``--data.*`` overrides as ``vipr fit``, so the cache it
fills is exactly the one that training reads (same backend, weights, preprocessing → same keys).
"""

from __future__ import annotations

from vipr.core.errors import ConfigError

SPLITS = ("train", "validation", "test")


def cache_flow(args: list[str]) -> dict:
    """Fill the flow cache for every frame pair of the train, validation and test splits.

    Returns the cache counters (``hits``, ``misses``, ``corrupt``, index counters), also printed.
    """
    from vipr.orchestration.cli import run_lightning_cli

    if any(arg in ("-h", "--help") for arg in args):
        print("usage: vipr cache-flow --config CONFIG [--config …] [--data.KEY VALUE …]\n\n"
              "Fills the flow cache of the config's data.flow section for the train, validation and "
              "test splits.\nOptions are those of `vipr fit` (see `vipr fit --help`).")
        return {}
    cli = run_lightning_cli(args, run=False)
    datamodule = cli.datamodule
    if getattr(datamodule, "flow", None) is None:
        raise ConfigError("cache-flow: the config has no data.init_args.flow section (an RPR config has one, "
                          "e.g. configs/rpr_quickstart.yaml)")
    datamodule.trainer = cli.trainer
    datamodule.setup("fit")
    datamodule.setup("test")
    counters = datamodule.fill_flow_cache(list(SPLITS), device=cli.trainer.strategy.root_device)
    datamodule.flow_cache.clean()
    print(f"flow cache {datamodule.flow_cache.root}: {counters['hits']} pairs already cached, "
          f"{counters['misses']} computed, {counters['corrupt']} corrupt entries replaced")
    return counters
