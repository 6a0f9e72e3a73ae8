"""`hilbench rerun --web` serves Rerun's web viewer from a child process that ends with it: SIGTERM to the
command (as a service manager or `kill` sends) leaves no rerun program serving, for a recording and for an
.rrd alike."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from server.viz.rerun_file import write_rrd


def children(pid: int) -> list[int]:
    tasks = Path(f"/proc/{pid}/task").iterdir()
    return [int(child) for task in tasks for child in (task / "children").read_text().split()]


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture(params=["csv", "rrd"])
def source(request, tmp_path) -> Path:
    t = np.arange(200) * 0.01
    if request.param == "rrd":
        times_ns = np.rint(t * 1e9).astype(np.int64)
        return write_rrd(tmp_path / "run.rrd", times_ns, {"/sim/engine_speed_rpm": 600 + t})
    path = tmp_path / "run.csv"
    path.write_text("time_s,engine_speed_rpm\n" + "".join(f"{a:.2f},{600 + a:.3f}\n" for a in t))
    return path


def test_sigterm_ends_the_viewer_it_serves(source, tmp_path):
    log = (tmp_path / "rerun.log").open("w+")
    command = subprocess.Popen([sys.executable, "-m", "server", "rerun", str(source), "--web"], stdout=log,
                               stderr=log, env={**os.environ, "HILBENCH_DATA_DIR": str(tmp_path)})
    deadline = time.monotonic() + 60
    while "Rerun web viewer at" not in (text := (tmp_path / "rerun.log").read_text()):
        assert command.poll() is None and time.monotonic() < deadline, text
        time.sleep(0.1)
    url = text.split("Rerun web viewer at ", 1)[1].split()[0]
    assert url.startswith("http://127.0.0.1:") and httpx.get(url, timeout=5).status_code == 200
    (viewer,) = children(command.pid)
    command.send_signal(signal.SIGTERM)
    command.wait(30)
    deadline = time.monotonic() + 10
    while alive(viewer):
        assert time.monotonic() < deadline, "the rerun program still runs after its command ended"
        time.sleep(0.1)
    with pytest.raises(httpx.TransportError):
        httpx.get(url, timeout=2)
