"""What the cockpit's browser tests share: a bench server in its own process (killed and started again on
the same port), a cockpit page in its own browser context, and screenshots saved as artifacts. Each test
module imports the fixtures `bench` (a server of its own) and `cockpits` (pages) from here."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from conftest import free_port

from server.client import BenchClient

VIEWPORT = {"width": 1280, "height": 800}
TABLET = {"width": 1024, "height": 768}


class BenchProcess:
    """`python -m server serve --port P` with its own data folder; `kill` is SIGKILL, `start` again takes
    the same port, as a user restarting the bench does."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None

    def start(self) -> BenchProcess:
        env = {**os.environ, "HILBENCH_DATA_DIR": str(self.data_dir)}
        log = self.log  # a file: a pipe nobody reads fills up and stalls the server
        command = [sys.executable, "-m", "server", "serve", "--port", str(self.port)]
        with log.open("a") as out:
            self.process = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert self.process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "bench server did not answer within 60 s"
            time.sleep(0.1)
        with BenchClient(self.url) as bench:
            bench.wait_until(lambda s: s.status != "compiling", timeout=600, poll_s=0.2)
        return self

    @property
    def log(self) -> Path:
        """What the server printed (its session's errors among it)."""
        return self.data_dir / "serve.log"

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(10)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(30)


class Cockpits:
    """Cockpit pages, each in a new browser context (its own client id and localStorage); on leaving, each
    gives up the control lease as a user does with Release, and its context is closed."""

    def __init__(self, browser, url: str) -> None:
        self.browser = browser
        self.url = url
        self.contexts = []

    def open(self, viewport: dict = VIEWPORT, init_script: str | None = None):
        context = self.browser.new_context(viewport=viewport)
        if init_script:
            context.add_init_script(init_script)
        self.contexts.append(context)
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.errors = errors
        page.goto(self.url + "/")
        page.wait_for_selector("#link-status[data-state=open]", timeout=15000)
        page.wait_for_function("document.querySelectorAll('#start-profile option').length > 0", timeout=15000)
        return page

    def __enter__(self) -> Cockpits:
        return self

    def __exit__(self, *exc) -> None:
        for context in self.contexts:
            for page in context.pages:
                if page.locator("#release").is_enabled():
                    page.click("#release")
                    page.wait_for_selector("#release[disabled]", timeout=5000)
            context.close()


@pytest.fixture(scope="module", name="bench")
def bench_fixture(browser, tmp_path_factory):
    """A bench server of the test module's own (skips with the browser where chromium is missing)."""
    server = BenchProcess(tmp_path_factory.mktemp("cockpit")).start()
    yield server
    server.stop()


@pytest.fixture(name="cockpits")
def cockpits_fixture(browser, bench):
    """Opens cockpit pages on the module's bench; they leave (releasing control) when the test ends."""
    with Cockpits(browser, bench.url) as pages:
        yield pages


def screenshot(page, tmp_path: Path, name: str) -> Path:
    """Save the page as an artifact under the test's temporary folder and print where."""
    path = tmp_path / f"{name}.png"
    page.screenshot(path=str(path))
    print(f"screenshot: {path}")
    return path


def start_by_hand(page, mode: str = "realtime") -> str:
    """Start a run driven by hand from the Driver simulation panel; returns its run id."""
    page.click("#tabbutton-driver")
    page.check("input[name=source][value=manual]")
    page.select_option("#start-mode", mode)
    before = page.evaluate("window.cockpit.link.frame?.run_id ?? null")
    page.click("#start-run")
    page.wait_for_function("""([before]) => { const id = window.cockpit.link.frame?.run_id;
        return id && id !== before && !document.getElementById('pedal').disabled; }""",
                           arg=[before], timeout=30000)
    return page.evaluate("window.cockpit.link.frame.run_id")


def sim_time(page) -> float:
    return float(page.evaluate("window.cockpit.link.frame.t"))


def wait_sim_time(page, seconds: float, timeout_ms: float = 30000) -> None:
    """Wait until the page's newest frame is past `seconds` of simulated time."""
    page.wait_for_function("([s]) => window.cockpit.link.frame?.t > s", arg=[seconds], timeout=timeout_ms)


def slide(page, selector: str, value: float) -> None:
    """Move a range input to `value` as a drag does (the input event)."""
    page.eval_on_selector(selector, "(e, v) => { e.value = String(v); e.dispatchEvent(new Event('input')); }",
                          value)
