"""The Rerun web viewer, served on 127.0.0.1 only, with analytics off.

rerun-sdk 0.41's in-process `serve_grpc` / `serve_web_viewer` bind 0.0.0.0, so the project starts
the `rerun` CLI instead, which takes `--bind`. `hil view RUN` serves a recorded run;
`hil rig --viewer` starts the same server empty and the nodes stream into it live.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any, Sequence

from suspension_hil.runtime.trace import disable_analytics, rerun_command

BIND = "127.0.0.1"
GRPC_PORT, WEB_PORT = 9876, 9090


def grpc_url(grpc_port: int = GRPC_PORT) -> str:
    return f"rerun+http://{BIND}:{grpc_port}/proxy"


def web_url(grpc_port: int = GRPC_PORT, web_port: int = WEB_PORT) -> str:
    return f"http://{BIND}:{web_port}/?url={grpc_url(grpc_port).replace('+', '%2B')}"


def serve(recordings: Sequence[Path] = (), grpc_port: int = GRPC_PORT,
          web_port: int = WEB_PORT, log: Any = None) -> subprocess.Popen[bytes]:
    """Start the web viewer (and its gRPC proxy) on 127.0.0.1; waits until it answers."""
    disable_analytics()
    cmd = rerun_command() + ["--serve-web", "--bind", BIND, "--port", str(grpc_port),
                             "--web-viewer-port", str(web_port), *map(str, recordings)]
    proc = subprocess.Popen(cmd, stdout=log or subprocess.DEVNULL, stderr=log or subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun viewer exited with code {proc.returncode}")
        try:
            urllib.request.urlopen(f"http://{BIND}:{web_port}/", timeout=1).close()
            socket.create_connection((BIND, grpc_port), timeout=1).close()
            return proc
        except OSError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the Rerun viewer did not answer within 60 s")


def stop(proc: subprocess.Popen[bytes]) -> None:
    """End the viewer and anything it started."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
