"""A bounded schemathesis run (its command line, as a user runs it) over the whole OpenAPI schema of a live
server: no 5xx, and no response whose status, content type or body is outside the schema."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import serve
from test_service_live import ready

from server.client import BenchClient

pytestmark = pytest.mark.slow
CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


def test_no_server_error_and_no_response_outside_the_schema(tmp_path):
    st = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    with serve(tmp_path) as (url, _), BenchClient(url) as bench:
        ready(bench)
        bench.start(mode="paused")  # a run, so run-bound routes answer too
        run = subprocess.run([st, "run", f"{url}/openapi.json", "--checks", CHECKS, "--max-examples", "10",
                              "--workers", "1", "--seed", "1", "--no-color"],
                             capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-4000:]
    selected, total = map(int, re.search(r"Selected: (\d+)/(\d+)", run.stdout).groups())
    tested = int(re.search(r"Tested: (\d+)", run.stdout).group(1))
    assert selected == total == tested > 25, run.stdout[-2000:]
