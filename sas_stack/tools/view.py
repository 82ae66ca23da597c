"""``sas-stack view``: a finished run's recording in the native viewer, or served to a browser.

The viewer is the Rerun of this environment (the one the recording was written with). The
served page's URL names the relay that feeds it the recording, so the page opens the run, not
Rerun's welcome screen; it is printed on the terminal.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path


class ViewError(Exception):
    """The viewer cannot start, or its ports are bad (one line, exit 2)."""


def checked_port(port: int | None, option: str) -> int | None:
    """A TCP port given on the command line, in [1, 65535] (None: none given)."""
    if port is not None and not 1 <= port <= 65535:
        raise ViewError(f"{option}: must be in [1, 65535], got {port}")
    return port


def viewer(arguments: list[str], quiet: bool = False) -> int:
    """Run the Rerun viewer of this environment with ``arguments`` until it ends or Ctrl-C.

    ``quiet``: only its warnings and errors (its INFO lines repeat the URL already printed),
    unless ``RUST_LOG`` says otherwise.
    """
    viewer = Path(sys.executable).parent / "rerun"
    if not viewer.is_file():
        viewer = Path(shutil.which("rerun") or "rerun")
    env = dict(os.environ)
    if quiet:
        env.setdefault("RUST_LOG", "warn")
    try:
        return subprocess.call([str(viewer), *arguments], env=env)
    except KeyboardInterrupt:
        return 0
    except OSError as exc:
        raise ViewError(f"view: cannot start the Rerun viewer {viewer}: {exc.strerror}") from None


def serve_recording(rrd: Path, host: str, port: int | None, grpc_port: int | None = None) -> int:
    """Serve ``rrd`` to a browser on ``host`` until Ctrl-C.

    ``port`` is the page's, ``grpc_port`` the relay's that feeds it the recording (free ones
    if None). The URL printed opens the recording; the page alone would open Rerun's welcome
    screen.
    """
    import socket
    from urllib.parse import quote

    def free() -> int:
        with socket.socket() as sock:
            sock.bind((host, 0))
            return sock.getsockname()[1]

    port = checked_port(port, "--web-port") or free()
    grpc_port = checked_port(grpc_port, "--grpc-port") or free()
    if port == grpc_port:
        raise ViewError(f"--web-port and --grpc-port: must differ, both are {port}")
    relay = f"rerun+http://{host}:{grpc_port}/proxy"
    print(f"serving {rrd} (Ctrl-C ends)", flush=True)
    print(f"web viewer: http://{host}:{port}/?url={quote(relay, safe='')}", flush=True)
    return viewer(
        [
            "--serve-web",
            "--bind",
            host,
            "--web-viewer-port",
            str(port),
            "--port",
            str(grpc_port),
            str(rrd),
        ],
        quiet=True,
    )
