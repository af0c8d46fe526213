"""A command's exit status: errors meant for the user end as one line, not a traceback.

Shared by the ``vipr`` console script (:mod:`vipr.orchestration.cli`) and the child processes of
a pipeline's stages side by side (:mod:`vipr.orchestration.schedule`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from vipr.core.errors import TrainingInterrupted, ViprError
from vipr.core.files import is_disk_full, no_space


def exit_status(action: Callable[[], int | None]) -> int:
    """Run ``action``; its status (0 for None), or the one line and status of an error meant for the
    user: 128 + the signal number for a run stopped by a signal, 2 for a ViprError or a full disk."""
    try:
        return action() or 0
    except TrainingInterrupted as error:
        print(f"vipr: {error}", file=sys.stderr)
        return 128 + error.signal_number
    except ViprError as error:
        print(f"vipr: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        # A write with no space left that no vipr code wrapped (a logger's file, a library's cache).
        if not is_disk_full(error):
            raise
        print(f"vipr: error: {no_space(error.filename or '.')}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vipr: interrupted", file=sys.stderr)
        return 130
