"""The `rerun` program beside the service: its gRPC server (which buffers the streams for viewers) and its
web viewer, or the native viewer, as a child process on ports of their own.

Why a child and not `rr.serve_grpc()`: in rerun-sdk 0.41 the SDK's server has no bind address and
listens on every interface, while the program takes `--bind`. The server keeps at most `memory_limit`
of log data for viewers that connect late (it drops the oldest beyond that); a viewer keeps its own.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import rerun_cli

from server.errors import UserInputError
from server.processes import die_with_parent
from server.viz.config import check_memory_limit

START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0
WILDCARDS = ("0.0.0.0", "::")


def rerun_program() -> Path:
    """The rerun binary bundled with the SDK (the `rerun` script only wraps it in a Python process)."""
    return Path(rerun_cli.__file__).parent / "rerun"


def free_port(host: str) -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


@dataclass
class RerunProcess:
    """A running rerun program: where the SDK streams to, and where a person looks."""

    process: subprocess.Popen
    grpc_url: str
    viewer_url: str | None
    log_path: Path

    def stop(self) -> None:
        """End the program (SIGTERM, then SIGKILL after STOP_TIMEOUT_S)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(STOP_TIMEOUT_S)


def _launch(arguments: list[str], log_path: Path, wait_for: list[tuple[str, int]]) -> subprocess.Popen:
    log = log_path.open("w", encoding="utf-8")
    env = {**os.environ, "RERUN_APP_ONLY": "true"}  # a tool of the bench: no first-run analytics prompt
    process = subprocess.Popen([str(rerun_program()), *arguments], stdout=log, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL, env=env, preexec_fn=die_with_parent)
    log.close()
    deadline = time.monotonic() + START_TIMEOUT_S
    while not all(_accepts(host, port) for host, port in wait_for):
        if process.poll() is not None or time.monotonic() > deadline:
            if process.poll() is None:
                process.kill()
            process.wait()
            tail = log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-3:]
            raise UserInputError(f"the rerun program did not start ({' / '.join(tail) or 'no output'}); "
                                 f"its log: {log_path}")
        time.sleep(0.05)
    return process


def url_host(bind: str) -> str:
    """The host a browser reaches a server bound to `bind` at (a wildcard bind: this machine's name)."""
    return socket.getfqdn() if bind in WILDCARDS else bind


def start_web_server(bind: str, memory_limit: str, log_dir: Path,
                     files: tuple[Path, ...] = ()) -> RerunProcess:
    """`rerun --serve-web`: the gRPC server and the web viewer on free ports of `bind` (serving `files`,
    .rrd recordings, too)."""
    probe = "127.0.0.1" if bind in WILDCARDS else bind
    grpc_port, web_port = free_port(bind), free_port(bind)
    process = _launch(["--serve-web", "--bind", bind, "--port", str(grpc_port), "--web-viewer-port",
                       str(web_port), "--server-memory-limit", check_memory_limit(memory_limit),
                       *map(str, files)],
                      log_dir / "rerun-serve.log", [(probe, grpc_port), (probe, web_port)])
    host = url_host(bind)
    grpc_url = f"rerun+http://{host}:{grpc_port}/proxy"
    return RerunProcess(process, grpc_url, f"http://{host}:{web_port}/?url={quote(grpc_url, safe='')}",
                        log_dir / "rerun-serve.log")


def start_native_viewer(memory_limit: str, log_dir: Path) -> RerunProcess:
    """The native viewer (it needs a display), listening for the SDK on a free loopback port."""
    port = free_port("127.0.0.1")
    process = _launch(["--bind", "127.0.0.1", "--port", str(port), "--memory-limit",
                       check_memory_limit(memory_limit), "--expect-data-soon"],
                      log_dir / "rerun-viewer.log", [("127.0.0.1", port)])
    return RerunProcess(process, f"rerun+http://127.0.0.1:{port}/proxy", None, log_dir / "rerun-viewer.log")
