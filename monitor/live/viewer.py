"""The recording's sinks: a file, the native viewer, the web viewer served on loopback."""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path
from urllib.parse import quote

import rerun as rr


def has_display() -> bool:
    """Whether a native viewer can open a window here (always on macOS and Windows)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _free_port(host: str) -> int:
    """A TCP port free on ``host`` now."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def open_recording(
    out: Path | None,
    view: bool,
    serve_web: bool,
    web_host: str = "127.0.0.1",
    web_port: int | None = None,
    grpc_port: int | None = None,
) -> rr.RecordingStream:
    """A recording stream to a file, the native viewer and/or the web viewer, all at once.

    The web viewer and its gRPC relay listen on ``web_host`` (loopback by default) at the
    ports given, or at free ones; the file sink stays (the recording is complete either way).
    """
    rec = rr.RecordingStream("sas_stack")
    sinks: list = []
    if out is not None:
        sinks.append(rr.FileSink(str(out)))
    if view and not has_display():
        print(
            "--view: no display here (DISPLAY and WAYLAND_DISPLAY are unset): recording only;"
            " afterwards: sas-stack view RUN_DIR --web",
            flush=True,
        )
        view = False
    if view:
        rec.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    relay = None
    if serve_web:
        relay = rr.RelayServerSink(web_host, grpc_port or _free_port(web_host))
        sinks.append(relay)
    if sinks:
        rec.set_sinks(*sinks)
    if relay is not None:
        port = web_port or _free_port(web_host)
        rr.serve_web_viewer(
            bind_ip=web_host, web_port=port, open_browser=False, connect_to=relay.uri
        )
        url = quote(relay.uri, safe="")  # a bare '+' in a query is a space
        print(f"web viewer: http://{web_host}:{port}/?url={url}", flush=True)
    return rec
