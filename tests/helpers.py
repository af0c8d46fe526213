"""What several test modules share: the expected-DataError check, a free loopback port and a
loopback HTTP server.

The server stands in for the sites vipr downloads from (torchvision's weights, FlowNet2-S,
the released datasets): the real download code runs, nothing leaves the machine.
"""

from __future__ import annotations

import http.server
import socket
import threading
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Iterator

import pytest

from vipr.core.errors import DataError


def data_error(call, *fragments: str) -> str:
    """Run ``call``, expect a DataError whose message contains every fragment; return the message."""
    with pytest.raises(DataError) as caught:
        call()
    message = str(caught.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


class QuietFiles(http.server.SimpleHTTPRequestHandler):
    """Serves a folder's files without a log line per request."""

    def log_message(self, *args):
        pass


def free_port() -> int:
    """A loopback port nothing listens on at this moment (bound, then released): for a server a
    test starts (DDP ranks, a live view), or as a port whose connection is refused."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def files_of(folder: Path):
    """A request handler serving the files under ``folder``."""
    return partial(QuietFiles, directory=str(folder))


@contextmanager
def loopback_server(handler) -> Iterator[str]:
    """An HTTP server with ``handler`` on 127.0.0.1 at a free port, in a thread; yields its base URL."""
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    # A short poll interval: shutdown() waits for the serving loop's next poll.
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.01}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()
