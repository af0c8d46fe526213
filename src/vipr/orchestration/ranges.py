"""The allowed range of every numeric option, checked once the options parse and before any work.

jsonargparse checks each option's type (``--data.batch_size many`` is one line already); this
module checks its value, with one table for every command, since an option's name means the same
thing wherever it appears (``batch_size`` of the data module, of the flow, of a sweep's stage):

* :data:`BY_KEY` holds the options whose meaning depends on their section (the trainer's, the
  checkpoint callback's, vipr synth's image size);
* :data:`BY_NAME` holds the rest, matched by the last part of the dotted key;
* any other float must be finite, and a dataset's crop must fit in its resized image.

An out-of-range value is a :class:`~vipr.core.errors.ConfigError` naming the key as the user types
it (``data.batch_size``, without ``init_args``), the value, and what is allowed. Sizes have upper
bounds too: ``--dataset.short_side 1e9`` would otherwise start a resize that fills the memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from jsonargparse import Namespace

from vipr.core.errors import ConfigError

# Larger than any sensible value, small enough that nothing allocates or spawns without bound.
MAX_PIXELS = 16384
MAX_WIDTH = 65536
MAX_WORKERS = 256
MAX_BATCH = 1 << 20


@dataclass(frozen=True)
class Range:
    """Allowed values: a number of ``kind`` in ``[low, high]`` (an open end where ``*_open``), None
    where ``none`` is true, or one of ``also``. A bool is never a number here."""

    kind: type
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    none: bool = True
    also: tuple = ()

    def allows(self, value: Any) -> bool:
        if value is None:
            return self.none
        if isinstance(value, (str, bool)):
            return value in self.also
        if not isinstance(value, (int, float)) or (self.kind is int and not float(value).is_integer()):
            return False
        if not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None and (value > self.high or (self.high_open and value == self.high)))

    def describe(self) -> str:
        what = "an integer" if self.kind is int else "a finite number"
        low, high = _shown(self.low), _shown(self.high)
        if low is not None and high is not None:
            what += f" in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"
        elif low is not None:
            what += f" {'>' if self.low_open else '≥'} {low}"
        return what + (f" (or {' or '.join(repr(value) for value in self.also)})" if self.also else "")


def _shown(bound: float | None) -> str | None:
    return None if bound is None else f"{bound:g}" if isinstance(bound, float) else str(bound)


def count(low: int = 1, high: int | None = None, **others) -> Range:
    return Range(int, low, high, **others)


def number(low: float | None = 0.0, high: float | None = None, **others) -> Range:
    return Range(float, low, high, **others)


FRACTION = number(0.0, 1.0)
POSITIVE = number(0.0, low_open=True)
NON_NEGATIVE = number(0.0)
# Lightning's limit_*_batches and overfit_batches: a share of the batches (float) or a number of them (int).
BATCH_LIMIT = (FRACTION, count(0))

BY_KEY: dict[str, Range | tuple[Range, ...]] = {
    "trainer.max_epochs": count(-1),  # -1: no limit
    "trainer.min_epochs": count(0),
    "trainer.max_steps": count(-1),
    "trainer.min_steps": count(0),
    "trainer.limit_train_batches": BATCH_LIMIT,
    "trainer.limit_val_batches": BATCH_LIMIT,
    "trainer.limit_test_batches": BATCH_LIMIT,
    "trainer.limit_predict_batches": BATCH_LIMIT,
    "trainer.overfit_batches": BATCH_LIMIT,
    "trainer.val_check_interval": (number(0.0, 1.0, low_open=True), count(1)),
    "trainer.check_val_every_n_epoch": count(1),
    "trainer.num_sanity_val_steps": count(-1),  # -1: the whole validation set
    "trainer.log_every_n_steps": count(1),
    "trainer.accumulate_grad_batches": count(1),
    "trainer.gradient_clip_val": NON_NEGATIVE,
    "trainer.num_nodes": count(1, 4096, none=False),
    "trainer.reload_dataloaders_every_n_epochs": count(0),
    "trainer.fast_dev_run": count(0, also=(True, False)),
    "checkpoint.interval_minutes": POSITIVE,
    "checkpoint.save_top_k": count(-1),
    "checkpoint.every_n_train_steps": count(0),
    "checkpoint.every_n_epochs": count(0),
    "nonfinite.max_skips": count(0),
    "seed_everything": count(0, 2**32 - 1, also=(True, False)),
    "seed": count(0, 2**32 - 1),  # vipr synth, vipr pipeline
    "width": count(8, MAX_PIXELS),  # vipr synth's images
    "height": count(8, MAX_PIXELS),
}

BY_NAME: dict[str, Range | tuple[Range, ...]] = {
    # sizes (pixels) and widths
    "short_side": count(1, MAX_PIXELS),
    "crop": count(1, MAX_PIXELS),
    "width": count(1, MAX_WIDTH),  # a network's; vipr synth's image --width is in BY_KEY
    "head_width": count(1, MAX_WIDTH),
    "lstm_hidden": count(1, MAX_WIDTH),
    "hidden": count(1, MAX_WIDTH),
    "hidden_size": count(1, MAX_WIDTH),
    "fc_hidden": count(1, MAX_WIDTH),
    "layers": count(1, 64),
    "zones": count(1, 256),  # flow zones per side (paper: 16)
    # batches, workers and frame counts
    "batch_size": count(1, MAX_BATCH),
    "prediction_batch_size": count(1, MAX_BATCH),
    "augmented_views": count(0, 1 << 10),
    "context": count(1, 1 << 10),
    "num_workers": count(0, MAX_WORKERS),
    "cached_workers": count(0, MAX_WORKERS, also=("auto",)),
    "threads": count(1, MAX_WORKERS),
    "frames": count(1, 1 << 24),
    "window": count(1, 1 << 16),
    "stride": count(1, 1 << 16),
    "stretch": count(2, 1 << 20),
    "stretches_per_epoch": count(1, MAX_BATCH),
    "truncate": count(1, 1 << 20),
    "holdout_segments": count(1, 1 << 16),
    "batchnorm_batches": count(0, MAX_BATCH),
    "total_steps": count(1),
    "lookahead": count(0, 1),
    # fractions and probabilities
    "dropout": number(0.0, 1.0, high_open=True),
    "holdout_fraction": number(0.0, 1.0, high_open=True),
    "warmup_fraction": number(0.0, 1.0, low_open=True, high_open=True),
    "synthetic_fraction": FRACTION,
    "crop_shift": FRACTION,
    "color_jitter": FRACTION,
    "probability": FRACTION,
    # learning rates, divisors and loss weights
    "learning_rate": POSITIVE,
    "backbone_learning_rate": POSITIVE,
    "lr": POSITIVE,
    "eps": NON_NEGATIVE,
    "weight_decay": NON_NEGATIVE,
    "momentum": FRACTION,
    "start_divisor": POSITIVE,
    "final_divisor": POSITIVE,
    "alpha": NON_NEGATIVE,
    "beta": NON_NEGATIVE,
    "gamma": NON_NEGATIVE,
    "nll_weight": NON_NEGATIVE,
    "noise_scale": NON_NEGATIVE,
    "input_scale": POSITIVE,
    "fps": POSITIVE,
    "max_unpacked_gb": POSITIVE,
    "foxglove_port": count(0, 65535),  # 0: any free port
    "foxglove_wait_s": NON_NEGATIVE,
    # lists whose every item follows the rule
    "betas": number(0.0, 1.0, high_open=True),
    "crop_scale": POSITIVE,
}
# Loss weights of the paper's α₁…α₃ and β₁…β₃ (alpha1, beta_2, …) share their family's rule.
FAMILIES = ("alpha", "beta")
# A stage's option about another stage's network carries its name (the E2E stage's rpr_layers).
STAGE_PREFIXES = ("apr_", "rpr_", "pe_")


def display_key(key: str) -> str:
    """The dotted key as a user types it: ``data.init_args.batch_size`` → ``data.batch_size``."""
    return key.replace(".init_args.", ".")


def rule_for(key: str) -> Range | tuple[Range, ...] | None:
    shown = display_key(key)
    if shown in BY_KEY:
        return BY_KEY[shown]
    name = shown.rsplit(".", 1)[-1]
    for prefix in STAGE_PREFIXES:  # the E2E stage's rpr_hidden is the RPR's hidden
        if name.startswith(prefix) and name[len(prefix):] in BY_NAME:
            name = name[len(prefix):]
    if name in BY_NAME:
        return BY_NAME[name]
    family = name.rstrip("0123456789_")
    return BY_NAME.get(family) if family in FAMILIES else None


def leaves(value: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf of a parsed config (namespaces, dicts, dataclasses)."""
    if isinstance(value, Namespace):
        value = vars(value)
    elif is_dataclass(value) and not isinstance(value, type):
        value = {field.name: getattr(value, field.name) for field in fields(value)}
    if isinstance(value, dict):
        for name, item in value.items():
            if not str(name).startswith("__"):
                yield from leaves(item, f"{prefix}.{name}" if prefix else str(name))
    else:
        yield prefix, value


def check_value(key: str, value: Any) -> None:
    """ConfigError unless ``value`` (each item of a list) is allowed at ``key``."""
    rule = rule_for(key)
    rules = rule if isinstance(rule, tuple) else (rule,)
    for item in value if isinstance(value, (list, tuple)) else [value]:
        if isinstance(item, (list, tuple, dict, Namespace)):
            continue  # nested values (a recall grid) are their command's to check
        if rule is None:
            if isinstance(item, float) and not math.isfinite(item):
                raise ConfigError(f"{display_key(key)}: {item} is not allowed; expected a finite number")
        elif not any(each.allows(item) for each in rules):
            expected = " or ".join(each.describe() for each in rules)
            raise ConfigError(f"{display_key(key)}: {item!r} is out of range; expected {expected}")


def check_options(config: Any) -> None:
    """Check every option of a parsed config (a command's namespace, LightningCLI's config of one
    subcommand) against its range, then the crop against the image it is cut from."""
    # The data module's `dataset` is a link of the `dataset` section: named (and checked) there.
    values = {key: value for key, value in leaves(config) if not key.startswith("data.init_args.dataset.")}
    for key, value in values.items():
        check_value(key, value)
    check_crops(values)


def check_crops(values: dict[str, Any]) -> None:
    """A centre crop must fit inside the resized frame (``dataset.crop`` ≤ ``dataset.short_side``;
    the flow's crop inside the flow's frame), and a crop-scale range must be ordered."""
    for section in ("dataset", "dataset.flow"):
        crop, side = values.get(f"{section}.crop"), values.get(f"{section}.short_side")
        if section == "dataset.flow" and side is None:
            side = values.get("dataset.short_side")
        if isinstance(crop, int) and isinstance(side, int) and crop > side:
            raise ConfigError(f"{section}.crop: {crop} is larger than the image it is cut from "
                              f"({section}.short_side {side}); expected at most {side}")
    for key, value in values.items():
        if key.endswith("crop_scale") and isinstance(value, (list, tuple)) and len(value) == 2 and value[0] > value[1]:
            raise ConfigError(f"{display_key(key)}: {list(value)} is not a range; expected [low, high] with low ≤ high")
