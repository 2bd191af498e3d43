"""The service in a background thread of the calling process: uvicorn serving create_app().

Used by the demo and the tests, which need a real server on 127.0.0.1 without a subprocess.
"""

from __future__ import annotations

import socket
import threading
import time

import httpx
import uvicorn

from gcs_service.app import create_app
from gcs_service.settings import Settings


def wait_ready(url: str, timeout_s: float = 60.0) -> None:
    """Poll `url`/readyz until it answers 200; RuntimeError with the last answer otherwise."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            r = httpx.get(f"{url}/readyz", timeout=2)
            if r.status_code == 200:
                return
            last = r.text
        except httpx.TransportError as exc:
            last = repr(exc)
        time.sleep(0.1)
    raise RuntimeError(f"service at {url} not ready in {timeout_s} s: {last}")


class EmbeddedServer:
    """uvicorn serving create_app(settings) on 127.0.0.1:settings.port in a daemon thread.

    The listening socket is bound here, before the thread starts, and handed to uvicorn: with
    port 0 the system picks a free port (`url` and `settings.port` say which), so no caller
    has to guess one that another process may take first.
    """

    def __init__(self, settings: Settings) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.socket.bind(("127.0.0.1", settings.port))
        port = int(self.socket.getsockname()[1])
        self.settings = settings if port == settings.port else settings.model_copy(
            update={"port": port})
        self.app = create_app(self.settings)
        config = uvicorn.Config(self.app, host="127.0.0.1", port=port, log_config=None,
                                lifespan="on", timeout_graceful_shutdown=2)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.socket]},
                                       daemon=True)
        self.url = f"http://127.0.0.1:{port}"

    def start(self, ready_timeout_s: float = 90.0) -> EmbeddedServer:
        """Start serving and return once /readyz says ready."""
        self.thread.start()
        wait_ready(self.url, ready_timeout_s)
        return self

    def stop(self) -> None:
        """Ask uvicorn to exit and wait for the thread (30 s at most)."""
        self.server.should_exit = True
        self.thread.join(30)
        self.socket.close()

    def __enter__(self) -> EmbeddedServer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
