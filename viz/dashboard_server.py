"""Lifecycle of a dashboard's viser server: start on a free (or given) port, report its address,
wait for a browser to connect, and stop it without leaking threads or ports.

Every dashboard in :mod:`viz` takes a running :class:`viser.ViserServer`; this module is the
one place that creates and stops them, so tests and the demo shut servers down the same way.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import time
import traceback
from collections.abc import Callable, Iterator

import viser

from torchref.exceptions import ConfigError

DEFAULT_HOST = "127.0.0.1"
"""Dashboards listen on localhost only: they are inspection tools, not services."""


def start_server(
    port: int = 0, host: str = DEFAULT_HOST, *, quiet: bool = True
) -> viser.ViserServer:
    """Start a viser server.

    Args:
        port: TCP port; 0 lets the OS pick a free one. Viser moves on to the next port if the
            requested one is taken, so read the bound port from :func:`server_url`.
        host: Interface to listen on.
        quiet: Swallow viser's start-up banner (the caller prints :func:`server_url` instead).

    Returns:
        The running server.

    Raises:
        ConfigError: ``port`` is outside [0, 65535].
    """
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"port must be an int in [0, 65535], got {port!r}")
    if quiet:
        # A browser's speculative pre-connections close before the websocket handshake; the
        # websockets library logs each one as an ERROR traceback, which is noise here.
        logging.getLogger("websockets.server").setLevel(logging.CRITICAL)
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
        server = viser.ViserServer(host=host, port=port, verbose=not quiet)
    return server


def server_url(server: viser.ViserServer) -> str:
    """The HTTP address a browser opens to see the dashboard."""
    return f"http://{server.get_host()}:{server.get_port()}/"


def wait_for_client(server: viser.ViserServer, timeout_s: float = 30.0) -> bool:
    """Block until at least one browser has connected (sent its first camera message).

    Returns:
        True if a client connected within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.get_clients():
            return True
        time.sleep(0.05)
    return False


def stop_server(server: viser.ViserServer) -> None:
    """Stop the server and its worker threads; quiet, and safe to call twice."""
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


@contextlib.contextmanager
def serving(port: int = 0, host: str = DEFAULT_HOST) -> Iterator[viser.ViserServer]:
    """Context manager: a started server, always stopped on exit."""
    server = start_server(port, host)
    try:
        yield server
    finally:
        stop_server(server)


def wait_until_interrupted(poll_s: float = 1.0) -> None:
    """Block the calling thread until Ctrl-C: dashboards serve from viser's own threads."""
    try:
        while True:
            time.sleep(poll_s)
    except KeyboardInterrupt:
        pass


def guarded(dashboard, fn: Callable[[], object]) -> Callable[[object], None]:
    """Wrap a GUI callback so that an error goes to the dashboard's status line, never to the
    server: appended to ``dashboard.errors`` and shown by ``dashboard._status``. Callbacks fired
    while ``dashboard._syncing`` is set (programmatic GUI updates) are ignored."""

    @functools.wraps(fn)
    def wrapped(_event: object) -> None:
        if getattr(dashboard, "_syncing", False):
            return
        try:
            fn()
            dashboard._status("ok")
        except Exception as err:  # noqa: BLE001 - a GUI callback must never kill the server
            msg = f"{type(err).__name__}: {err}"
            dashboard.errors.append(msg + "\n" + traceback.format_exc(limit=3))
            dashboard._status(f"**error** {msg}")

    return wrapped


def serve_dashboard(
    server: viser.ViserServer,
    dashboard,
    *,
    screenshot=None,
    serve: bool = True,
    prepare: Callable[[], object] | None = None,
) -> None:
    """The common tail of a single-dashboard entry point (the numbered examples).

    Runs ``prepare`` (e.g. wait for the first rollout), then either saves a headless-Chromium
    screenshot or serves until Ctrl-C (or neither, with ``serve=False``); always closes the
    dashboard and stops the server, and exits with an error if a GUI callback failed.
    """
    try:
        if prepare is not None:
            prepare()
        if screenshot is not None:
            from viz.dashboard_browser import capture

            capture(server_url(server), screenshot, ready=lambda: bool(server.get_clients()))
            print(f"screenshot: {screenshot}")
        elif serve:
            wait_until_interrupted()
    except KeyboardInterrupt:
        pass
    finally:
        dashboard.close()
        stop_server(server)
    if dashboard.errors:
        raise SystemExit(f"dashboard errors: {dashboard.errors}")
