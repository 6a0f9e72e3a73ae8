"""Shared fixtures: a data folder of the test session's own, the VECTO data folder, `app_in_uvicorn` (the
bench app in uvicorn in a thread), `serve` (a server in a process of its own), a headless chromium, a Dask
cluster of two worker processes; and every kernel compiled once before the first test."""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from server.paths import vecto_dir

CHROMIUM_PATH = "/usr/bin/chromium"


def pytest_sessionstart(session: pytest.Session) -> None:
    """A cold numba cache is compiled once for the whole run, here, rather than by whichever test (or
    process a test starts: the CLI's, the bench's children) first calls each kernel; every test and
    process then loads from the same cache folder."""
    from server.commands.kernels import compile_kernels

    compile_kernels(stream=sys.__stderr__)


@pytest.fixture(scope="session", autouse=True)
def data_dir(tmp_path_factory) -> Path:
    """Recordings and the run registry of this test session, never the user's (HILBENCH_DATA_DIR)."""
    path = tmp_path_factory.mktemp("hilbench-data")
    os.environ["HILBENCH_DATA_DIR"] = str(path)
    return path


def ready(session, timeout_s: float = 600.0):
    """Wait until a started Session has compiled (or loaded) its kernels; returns it."""
    deadline = time.monotonic() + timeout_s
    while session.status == "compiling":
        assert time.monotonic() < deadline, f"kernels did not compile within {timeout_s:g} s"
        time.sleep(0.1)
    return session


@contextmanager
def service_client(folder: Path, **session_options) -> Iterator:
    """A FastAPI TestClient of the service on its own data folder, once its kernels are loaded."""
    from fastapi.testclient import TestClient

    from server.api.config import ServiceConfig
    from server.api.main import create_app
    from server.service.session import Session

    session = Session(folder, **session_options)
    with TestClient(create_app(ServiceConfig(data_dir=folder), session=session),
                    base_url="http://127.0.0.1:8000") as client:
        ready(session)
        yield client


WS_URL = "ws://127.0.0.1:8000/ws"  # service_client's WebSocket (TestClient names its own host otherwise)


def issued(client, label: str = "test") -> dict[str, str]:
    """Headers of a new client of a TestClient's server: its X-Client-Id (issued by POST /api/clients)."""
    response = client.post("/api/clients", json={"label": label})
    assert response.status_code == 201, response.text
    return {"X-Client-Id": response.json()["client_id"]}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextmanager
def serve(data_dir: Path, *args: str, env: dict[str, str] | None = None,
          timeout_s: float = 120.0) -> Iterator[tuple[str, subprocess.Popen]]:
    """`hilbench serve ARGS` on `data_dir` in a process of its own (its environment with `env`); yields
    (url, process) once /api/health answers (200, or 401 in token mode), and ends it after."""
    port = free_port()
    log = data_dir.parent / f"serve-{port}.stderr"  # a file, not a pipe: a chatty server never blocks on it
    data_dir.mkdir(parents=True, exist_ok=True)
    with open(log, "w+") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "server", "serve", "--port", str(port), *args],
                                   env={**os.environ, "HILBENCH_DATA_DIR": str(data_dir), **(env or {})},
                                   stdout=subprocess.DEVNULL, stderr=stderr, text=True)
        url = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    if httpx.get(url + "/api/health", timeout=1).status_code in (200, 401):
                        break
                except httpx.TransportError:
                    pass
                assert process.poll() is None, log.read_text()
                assert time.monotonic() < deadline, f"the server did not answer within {timeout_s:g} s"
                time.sleep(0.1)
            yield url, process
        finally:
            if process.poll() is None:
                process.terminate()
                process.wait(30)


@pytest.fixture(scope="session")
def vecto() -> Path:
    """The VECTO reference data folder; tests that need it skip, saying why, where it is absent."""
    folder = vecto_dir()
    if not (folder / "truck_40t_declaration").is_dir():
        pytest.skip(f"VECTO data not found at {folder} (set HILBENCH_VECTO_DIR)")
    return folder


@contextmanager
def app_in_uvicorn(app, port: int | None = None, timeout_s: float = 600.0) -> Iterator[str]:
    """The bench app served by uvicorn in a thread on 127.0.0.1 (a free port unless `port`); yields its base
    URL once it listens and its session's kernels are ready, and stops it after."""
    import uvicorn

    port = port or free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + timeout_s
        while not server.started:
            assert time.monotonic() < deadline, f"the bench server did not start within {timeout_s:g} s"
            time.sleep(0.05)
        ready(app.state.session, timeout_s)
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)


@pytest.fixture(scope="session")
def browser():
    """Debian's chromium driven by Playwright, headless; skips where chromium is not installed."""
    if not Path(CHROMIUM_PATH).exists() and shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(
            executable_path=CHROMIUM_PATH,
            headless=True,
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
            ],
        )
        yield launched
        launched.close()


@pytest.fixture
def page(browser):
    """A fresh browser page per test."""
    context = browser.new_context()
    new_page = context.new_page()
    yield new_page
    context.close()


@pytest.fixture(scope="module")
def dask_scheduler() -> Iterator[str]:
    """A Dask LocalCluster of two worker processes (one thread each) on loopback, for one test module;
    yields its scheduler's address and closes it after the module."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as cluster:
        yield cluster.scheduler_address
