"""The bench's FMR in a process of its own (`--ecu process`): started with the run's calibration, bus and
mode, ready once it says so, and ended with the run, or with the bench however the bench ends (the kernel
sends it SIGTERM when the thread that started it ends: `processes.die_with_parent`)."""

from __future__ import annotations

import os
import selectors
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from server.errors import UserInputError
from server.processes import die_with_parent
from server.sim.ecu.boundary import EcuSpec
from server.sim.ecu.fmr import FmrParams
from server.sim.ecu.fmr_node import save_calibration

READY_LINE = "hilbench-ecu-fmr ready"
START_TIMEOUT_S = 120.0  # a cold numba cache compiles the FMR's kernels in the child first


class FmrProcess:
    """A running `hilbench ecu fmr` child on the spec's bus."""

    def __init__(self, spec: EcuSpec, params: FmrParams, step_s: float) -> None:
        self.spec = spec
        self._folder = tempfile.TemporaryDirectory(prefix="hilbench-fmr-")
        calibration = Path(self._folder.name) / "fmr_calibration.npz"
        save_calibration(params, str(calibration))
        command = [sys.executable, "-m", "server", "ecu", "fmr", "--can-interface", spec.interface,
                   "--can-channel", spec.channel, "--calibration", str(calibration), "--step", repr(step_s)]
        if spec.lockstep:
            command.append("--lockstep")
        self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._wait_ready()

    @property
    def pid(self) -> int:
        return self.process.pid

    def _wait_ready(self) -> None:
        """Until the child prints its ready line; a child that ends first is an error with its message."""
        selector = selectors.DefaultSelector()
        selector.register(self.process.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + START_TIMEOUT_S
        try:
            while time.monotonic() < deadline:
                if selector.select(timeout=0.5):
                    line = self.process.stdout.readline()
                    if line.strip() == READY_LINE:
                        return
                    if line == "":
                        break
                if self.process.poll() is not None:
                    break
        finally:
            selector.close()
        try:
            self.process.wait(timeout=5.0)
            message = self.process.stderr.read().strip().splitlines()
        except subprocess.TimeoutExpired:
            message = []
        status = self.process.poll()
        self.close()
        if message:
            raise UserInputError(message[-1])
        if status is not None:
            raise UserInputError(f"--ecu process: the FMR process ended (exit status {status}) before it was "
                                 f"ready")
        raise UserInputError(f"--ecu process: the FMR process did not start within {START_TIMEOUT_S:g} s")

    def close(self) -> None:
        """End the child (SIGTERM, then SIGKILL after 5 s) and remove its calibration."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        for stream in (self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()
        self._folder.cleanup()
