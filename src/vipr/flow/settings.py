"""The ``dataset.flow`` section of a config: which flow backend, its weights, and how frames are prepared.

Example (YAML)::

    dataset:
      flow:
        backend: dis            # dis | flownet2s | raft_small | raft_large; null: the default rule
        weights: null           # the networks' weights: a local path or an http(s) URL
                                # (FlowNet2-S_checkpoint.pth.tar), or torchvision's name for RAFT
                                # (Raft_Small_Weights.C_T_V2, default)
        options: {preset: medium}
        zones: 16               # zones per side of the RPR's input (paper §3.2: 16; §6 also tries 3)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vipr.flow.backend import FlowBackend
from vipr.flow.cache import FlowCache
from vipr.flow.factory import build_flow_backend
from vipr.flow.preprocessing import FlowPreprocessing
from vipr.flow.zones import ZONES


@dataclass
class FlowSettings:
    """Flow for the RPR (paper §3.2; docs/design.md §4).

    Attributes:
        backend: ``dis``, ``flownet2s``, ``raft_small``, ``raft_large``; None: ``flownet2s`` when
            ``weights`` is given, else ``dis``.
        weights: weights of a network backend: a local path; an http(s) URL, downloaded once into
            torch.hub's cache (``<TORCH_HOME>/hub/checkpoints``); for RAFT also torchvision's
            weight name (``Raft_Large_Weights.C_T_SKHT_V2``, ``default``), downloaded the same way.
        options: backend options (e.g. ``preset: fast`` for DIS, ``num_flow_updates: 6`` for RAFT).
        short_side: frames are resized so that their shorter side has this length before the
            flow; None keeps the stored size.
        crop: side of the centre crop the flow is computed on (the paper: 224, the APR's crop);
            None uses the whole frame.
        zones: zones per side of the flow field: the RPR reads ``2 · zones²`` features per pair
            (paper §3.2: 16 × 16; §6's end-to-end variant also tries 3 × 3). The RPR and E2E
            stages take it from here (``vipr fit`` sets their ``model.zones``), the PE from the
            RPR checkpoint; the flow cache keys include it.
        units: zone features in ``pixels`` (the paper's fixed-size crops) or as a ``fraction`` of
            the image width and height (for mixing image sizes).
        store_flow: also cache the full flow fields (float16), to look at them.
        batch_size: pairs per backend call when a network backend fills the cache.
    """

    backend: Literal["dis", "flownet2s", "raft_small", "raft_large"] | None = None
    weights: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    short_side: int | None = None
    crop: int | None = None
    zones: int = ZONES
    units: Literal["pixels", "fraction"] = "pixels"
    store_flow: bool = False
    batch_size: int = 16

    def build_backend(self) -> FlowBackend:
        return build_flow_backend(self.backend, self.weights, **self.options)

    def build_cache(self, root: Path, backend: FlowBackend) -> FlowCache:
        return FlowCache(root, backend=backend, preprocessing=FlowPreprocessing(self.short_side, self.crop),
                         zones=self.zones, units=self.units, store_flow=self.store_flow)
