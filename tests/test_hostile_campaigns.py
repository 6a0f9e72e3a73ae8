"""The campaign route probed as an attacker (or an unlucky operator) would, issue 25: a posted campaign reads
no file outside the folders a start request may name, whether or not the file is there, and no message
carries a file's contents or grows without bound; YAML aliases are refused where they stand; a file too big
is refused before it is read; the CAN interfaces a request may open are the operator's choice; a campaign
interrupted by a SIGKILLed server is reconciled with its results, reported, and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import psutil
import pytest
from conftest import issued, serve, service_client

from server.api.config import ServiceConfig
from server.campaign.results import read_results
from server.campaign.store import RESULT_FILE
from server.client import BenchClient, BenchError, issued_headers
from server.errors import UserInputError
from server.paths import vecto_dir
from server.service.can_access import check_can_bus
from server.sim.scenarios.profiles import read_yaml

IDLE = "truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 1"
SECRET = "SECRET-LINE-1,speed\nSECRET-LINE-2,3\n"  # what a file outside the allowed folders holds
# fields that name a file: (the key its message names, a document with {path} in that field, the suffix)
FILE_FIELDS = [
    ("base.truck", "base: {{truck: '{path}', initial: {{gear: 0}}, duration_s: 1}}\nmatrix: {{seeds: [1]}}",
     ".vecto"),
    ("matrix.trucks[0]", "base: {{initial: {{gear: 0}}, duration_s: 1}}\nmatrix: {{trucks: ['{path}']}}",
     ".vecto"),
    ("base.cycle", "base: {{truck: v8_420kw_40t, cycle: '{path}'}}\nmatrix: {{seeds: [1]}}", ".csv"),
    ("matrix.operating_points.a.cycle",
     "base: {{truck: v8_420kw_40t}}\nmatrix: {{operating_points: {{a: {{cycle: '{path}'}}}}}}", ".vdri"),
    ("base.turbo", "base: {{truck: v8_420kw_40t, duration_s: 1, turbo: 'lolimot:{path}'}}\n"
                   "matrix: {{seeds: [1]}}", ".npz"),
    ("base.profile", "base: {{profile: '{path}'}}\nmatrix: {{seeds: [1]}}", ".yaml"),
    ("cases[0].profile", "base: {{truck: v8_420kw_40t, duration_s: 1}}\ncases: [{{profile: '{path}'}}]",
     ".yaml"),
]
# how a path can lead outside: absolute, ../ from the server's working folder, vecto:../ from the VECTO folder
FORMS = ["absolute", "relative", "vecto"]
# every list holds nine of the one before: 9**7 strings from a few hundred bytes, each alias a reference
BOMB = "name:\n  - &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"  - &{name} [{', '.join([f'*{before}'] * 9)}]\n"
    for before, name in zip("abcdef", "bcdefg", strict=True)) + "matrix: {seeds: [1]}\n"


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hostile")
    with service_client(folder) as client:
        client.headers.update(issued(client, "hostile"))
        yield client


def post(api, document: str) -> httpx.Response:
    return api.post("/api/campaigns", json={"yaml": document})


def refused(api, document: str) -> str:
    """The 422's message of a posted document; nothing started."""
    response = post(api, document)
    assert response.status_code == 422, response.text[:2000]
    assert api.get("/api/campaigns").json() == []
    return response.json()["detail"]


def bytes_read() -> int:
    """Bytes this process has read through read(2) and its kind so far (/proc/self/io rchar)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    raise AssertionError("no rchar in /proc/self/io")


def test_etc_passwd_as_a_profile_is_refused_in_a_short_message_without_a_line_of_it(api):
    detail = refused(api, "base: {profile: /etc/passwd}\nmatrix: {seeds: [1]}")
    assert detail.startswith("yaml: base.profile: ") and "driver_profiles" in detail, detail[:500]
    assert len(detail) < 600, len(detail)
    lines = [line for line in Path("/etc/passwd").read_text().splitlines() if line.strip()]
    assert not [line for line in lines if line in detail]


def _outside_path(form: str, file: Path) -> str:
    if form == "absolute":
        return str(file)
    if form == "relative":
        return os.path.relpath(file, Path.cwd())
    return "vecto:" + os.path.relpath(file, vecto_dir())


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize(("key", "template", "suffix"), FILE_FIELDS, ids=[f[0] for f in FILE_FIELDS])
def test_a_path_outside_its_folder_is_refused_the_same_whether_the_file_is_there_or_not(
        api, tmp_path, key, template, suffix, form):
    if form == "vecto" and suffix in (".npz", ".yaml"):
        pytest.skip("vecto: names trucks and cycles only")
    there = tmp_path / f"hostile{suffix}"
    there.write_text(SECRET)
    absent = tmp_path / "absent" / f"hostile{suffix}"
    messages = []
    for file in (there, absent):
        given = _outside_path(form, file)
        detail = refused(api, template.format(path=given))
        assert "SECRET" not in detail and len(detail) < 600, detail[:2000]
        assert detail.startswith(f"yaml: {key}: "), detail
        messages.append(detail.replace(given, "PATH").replace(given.removeprefix("vecto:"), "PATH"))
    assert messages[0] == messages[1]


@pytest.mark.parametrize("document", [
    BOMB,
    "base: &idle {truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 1}\ncases: [*idle]",
    "base: &idle {truck: v8_420kw_40t, duration_s: 1}\ncases: [{<<: *idle, seed: 2}]",
], ids=["billion laughs", "alias", "merge key"])
def test_yaml_aliases_are_refused_where_they_stand(api, document):
    detail = refused(api, document)
    first = next(i for i, line in enumerate(document.splitlines()) if "*" in line) + 1
    assert detail.startswith(f"yaml: not a YAML document at line {first}, column "), detail[:500]
    assert "alias" in detail and "not allowed" in detail and len(detail) < 300, detail[:500]


def test_yaml_nested_too_deeply_is_refused(api):
    detail = refused(api, "name: " + "[" * 20000 + "]" * 20000 + "\nmatrix: {seeds: [1]}")
    assert detail.startswith("yaml: not a YAML document at line 1, column ") and detail.endswith(
        ": nested deeper than 64 levels"), detail[:500]


def test_every_message_is_bounded_in_size(api):
    names = ", ".join(["somewhat-long-name"] * 8000)  # a 160 kB document, within the request's bound
    detail = refused(api, f"name: [{names}]\nmatrix: {{seeds: [1]}}")
    assert detail.startswith("yaml: name: expected a name, got ['somewhat-long-name', ")
    assert len(detail) < 2200 and detail.endswith(" characters more)"), detail[-200:]


def test_a_1_gb_profile_is_refused_without_reading_it(api, tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as file:
        file.truncate(2**30)  # sparse: costs no disk
    before = bytes_read()
    detail = refused(api, f"base: {{profile: '{big}'}}\nmatrix: {{seeds: [1]}}")
    assert bytes_read() - before < 2**24
    assert detail.startswith("yaml: base.profile: ")


def test_the_yaml_reader_refuses_a_file_over_its_bound_before_reading_it(tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as file:
        file.truncate(2**30)
    before = bytes_read()
    with pytest.raises(UserInputError, match="big.yaml: 1073741824 bytes; a YAML document may have at most "
                                             "1048576"):
        read_yaml(big)
    assert bytes_read() - before < 2**24


@pytest.mark.parametrize("document", [
    f"base: {{{IDLE}, bus: 'socketcan:can0'}}\nmatrix: {{seeds: [1]}}",
    f"base: {{{IDLE}}}\nmatrix: {{operating_points: {{a: {{}}, b: {{bus: 'socketcan:vcan0'}}}}}}",
], ids=["base", "operating point"])
def test_a_campaign_opens_no_can_interface_the_operator_did_not_allow(api, document):
    detail = refused(api, document)
    assert detail.startswith("yaml: run ") and ": bus: 'socketcan:" in detail, detail
    allowed = "allowed: inprocess, virtual, udp_multicast "
    assert f"CAN interface socketcan is not allowed here; {allowed}" in detail, detail
    assert "hilbench serve --can-interfaces" in detail


def test_the_allowed_can_interfaces_are_the_servers_option():
    check_can_bus("bus", "inprocess", ())
    check_can_bus("bus", "virtual:hil", ("virtual",))
    check_can_bus("bus", "socketcan:can0", ("virtual", "socketcan"))
    with pytest.raises(UserInputError, match="bus: 'virtual:hil': CAN interface virtual is not allowed here; "
                                             "allowed: inprocess "):
        check_can_bus("bus", "virtual:hil", ())
    assert ServiceConfig(data_dir=Path(".")).can_interfaces == ("virtual", "udp_multicast")
    with pytest.raises(UserInputError, match="--can-interfaces: unknown interface 'can0'; interfaces are "
                                             ".*socketcan.*udp_multicast.*virtual"):
        ServiceConfig(data_dir=Path("."), can_interfaces=("virtual", "can0"))
    result = subprocess.run([sys.executable, "-m", "server", "serve", "--can-interfaces", "virtual,bogus"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "--can-interfaces: unknown interface 'bogus'" in result.stderr


# eight idle runs of 2 s, to be cut short by a SIGKILL of the server
KILLED = """
name: killed
base: {truck: v8_420kw_40t, initial: {gear: 0}, duration_s: 2}
matrix: {seeds: [1, 2, 3, 4, 5, 6, 7, 8]}
report: {plot: [engine_speed_rpm]}
"""


def campaign_rows(bench: BenchClient, campaign_id: str) -> list:
    return [r for r in bench.runs() if r.source == f"campaign:{campaign_id}"]


@pytest.mark.slow
def test_a_campaign_of_a_sigkilled_server_is_reconciled_reported_and_resumed(tmp_path):
    with serve(tmp_path, "--rerun", "off", "--no-viser") as (url, server):
        posted = httpx.post(f"{url}/api/campaigns", json={"yaml": KILLED}, timeout=30,
                            headers=issued_headers(url, "campaigner"))
        assert posted.status_code == 202, posted.text
        campaign_id = posted.json()["id"]
        out = tmp_path / "campaigns" / campaign_id
        deadline = time.monotonic() + 300
        while len(list(out.glob(f"runs/*/{RESULT_FILE}"))) < 2:
            assert server.poll() is None and time.monotonic() < deadline, "no two runs made in time"
            time.sleep(0.02)
        children = psutil.Process(server.pid).children(recursive=True)
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=30)
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"campaign processes outlived the server: {alive}"
    made = {p.parent.name for p in out.glob(f"runs/*/{RESULT_FILE}")}
    assert 2 <= len(made) < 8

    with serve(tmp_path, "--rerun", "off", "--no-viser") as (url, _), BenchClient(url) as bench:
        job = bench.campaign(campaign_id)
        assert job.status == "interrupted" and f"{len(made)} of 8 runs made" in job.error
        rows = campaign_rows(bench, campaign_id)
        assert sorted(r.spec["hash"] for r in rows) == sorted(made)  # every result has its row, once
        assert sorted(job.runs) == sorted(r.id for r in rows) and {r.status for r in rows} == {"finished"}
        assert "killed" in bench.campaign_report(campaign_id)
        table = read_results(out)
        assert sum(r["outcome"] == "not run" for r in table) == 8 - len(made)

        with pytest.raises(BenchError, match="404: no campaign 'c20260101-000000-abcdef'"):
            bench.resume_campaign("c20260101-000000-abcdef")
        resumed = bench.resume_campaign(campaign_id)
        assert resumed.status == "starting" and resumed.total == 8 and resumed.workers == 1
        with pytest.raises(BenchError, match=f"409: campaign {campaign_id} is running"):
            bench.resume_campaign(campaign_id)
        done = bench.wait_for_campaign(campaign_id, timeout=300)
        assert done.status == "finished" and done.summary["outcomes"] == {"passed": 8}, done
        assert done.summary["ran"] == 8 - len(made)  # only what was missing
        rows = campaign_rows(bench, campaign_id)
        assert len(rows) == len({r.spec["hash"] for r in rows}) == 8 and sorted(done.runs) == sorted(
            r.id for r in rows)
        with pytest.raises(BenchError, match=f"409: campaign {campaign_id} is finished"):
            bench.resume_campaign(campaign_id)
    assert json.loads((out / "job.json").read_text())["status"] == "finished"
