"""CLI contract: bad options are one line on stderr with exit status 2, never a traceback."""

import subprocess
import sys


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server", *args], capture_output=True, text=True, timeout=60
    )


def test_unknown_verb_is_one_line_exit_2():
    result = run_cli("frobnicate")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert "frobnicate" in result.stderr


def test_bad_port_names_the_option_and_range():
    result = run_cli("serve", "--port", "0")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "--port" in lines[0] and "[1, 65535]" in lines[0]
    assert "Traceback" not in result.stderr
