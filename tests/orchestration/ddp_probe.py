"""``python ddp_probe.py fit …``: the ``vipr`` command, recording the work that must happen once.

tests/orchestration/test_ddp.py starts both ranks with this script, as torchrun would, so each
process (and its DataLoader workers, forked from it) appends the key of every flow cache entry
it writes to ``$PROBE_DIR/puts-<pid>.txt``, and the description of every PE input computation
(APR and RPR predictions of a split) to ``$PROBE_DIR/pe-inputs-<pid>.txt``.
"""

import os
import sys

from vipr.orchestration.cli import main
from vipr.flow.cache import FlowCache

_put = FlowCache.put


def recording_put(self, key, *args, **kwargs):
    with open(os.path.join(os.environ["PROBE_DIR"], f"puts-{os.getpid()}.txt"), "a") as file:
        file.write(key + "\n")
    return _put(self, key, *args, **kwargs)


FlowCache.put = recording_put

import vipr.stages.pe_inputs as stage_inputs  # noqa: E402

_compute = stage_inputs.compute_window_predictions


def recording_compute(*args, **kwargs):
    with open(os.path.join(os.environ["PROBE_DIR"], f"pe-inputs-{os.getpid()}.txt"), "a") as file:
        file.write(kwargs.get("description", "") + "\n")
    return _compute(*args, **kwargs)


stage_inputs.compute_window_predictions = recording_compute

if __name__ == "__main__":
    sys.exit(main())
