"""``python ddp_probe.py fit …``: the ``vipr`` command, recording every flow cache write.

Lightning's DDP launcher starts the other ranks by running this same script again, so each
process (and its DataLoader workers, forked from it) appends the key of every entry it
writes to ``$PROBE_DIR/puts-<pid>.txt``.
"""

import os
import sys

from vipr.cli import main
from vipr.flow.cache import FlowCache

_put = FlowCache.put


def recording_put(self, key, *args, **kwargs):
    with open(os.path.join(os.environ["PROBE_DIR"], f"puts-{os.getpid()}.txt"), "a") as file:
        file.write(key + "\n")
    return _put(self, key, *args, **kwargs)


FlowCache.put = recording_put

if __name__ == "__main__":
    sys.exit(main())
