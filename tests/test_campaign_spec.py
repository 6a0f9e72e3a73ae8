"""Campaign files: checks that name the file, key and what is allowed; the matrix's expansion into runs;
their hashes; the ECU's designed reactions to each fault. Nothing here runs the loop."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from server.campaign.reactions import expected_reaction
from server.campaign.runs import expand_runs
from server.campaign.spec import load_campaign, parse_campaign
from server.errors import UserInputError

IDLE = {"truck": "v8_420kw_40t", "initial": {"gear": 0}, "duration_s": 2}


def campaign(tmp_path: Path, doc: dict, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", "campaign", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize(("doc", "needles"), [
    ({"base": IDLE, "matrix": {"seeds": [1]}, "colour": "red"}, ["unknown key 'colour'", "matrix", "cases"]),
    ({"base": IDLE, "matrix": {"faults": [{"target": "pedal", "kind": "melted", "start_s": 1}]}},
     ["matrix.faults[0].kind", "'melted'", "open_circuit", "injector_off"]),
    ({"base": IDLE, "matrix": {}}, ["matrix: empty", "operating_points", "seeds"]),
    ({"base": IDLE}, ["matrix: empty"]),
    ({"base": IDLE, "matrix": {"seeds": []}}, ["matrix.seeds: empty list"]),
])
def test_a_bad_campaign_is_one_line_naming_file_key_and_allowed_and_nothing_runs(tmp_path, doc, needles):
    path = campaign(tmp_path, doc)
    out = tmp_path / "out"
    result = cli(str(path), "--out", str(out))
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert str(path) in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out.exists()


@pytest.mark.parametrize(("doc", "needle"), [
    ({"base": IDLE, "matrix": {"params": {"payload_kg": [1e6]}}},
     "matrix.params.payload_kg[0]: payload_kg must"),
    ({"base": IDLE, "matrix": {"params": {"boost": [1]}}}, "matrix.params: unknown key 'boost'"),
    ({"base": IDLE, "matrix": {"faults": [{"target": "pedal", "kind": "offset", "start_s": 1,
                                           "value": 0.2}]}},
     "matrix.faults[0].expect: offset on pedal needs the checks"),
    ({"base": IDLE, "matrix": {"faults": [{"target": "cyl9", "kind": "injector_off", "start_s": 1}]}},
     "cylinder must be within [1, 8], got cyl9"),
    ({"base": IDLE, "matrix": {"faults": [{"target": "pedal", "kind": "injector_off", "start_s": 1}]}},
     "matrix.faults[0].kind: injector_off needs a cylinder"),
    ({"base": IDLE, "matrix": {"faults": [{"target": "pedal", "kind": "stuck", "start_s": 5}]}},
     "start_s 5 is not before the run's end"),
    ({"base": IDLE, "matrix": {"step_s": [0.0003]}}, "must be a whole number of base steps"),
    ({"base": {**IDLE, "initial": {"gear": 0, "rpm": 1}}, "matrix": {"seeds": [1]}},
     "initial: unknown key 'rpm'"),
    ({"base": IDLE, "matrix": {"seeds": [1]}, "expectations": [{"signal": "x", "window_s": [0, 1], "min": 2,
                                                                  "max": 1}]}, "expectations[0].max"),
    ({"base": IDLE, "matrix": {"seeds": [1]}, "expectations": [{"dtc": "maybe"}]}, "expectations[0].dtc"),
    ({"base": {"profile": "no_such_profile"}, "matrix": {"seeds": [1]}}, "base.profile: profile 'no_such"),
    ({"base": IDLE, "matrix": {"seeds": [1]}, "cases": [{"operating_point": "idle"}]},
     "cases[0].operating_point: expected one of matrix.operating_points"),
    ({"base": IDLE, "matrix": {"seeds": [1]}, "report": {"rows": "colour"}}, "report.rows"),
    ({"base": IDLE, "matrix": {"seeds": [1]}, "report": {"plot": ["boost"]}},
     "report.plot: no signal 'boost'"),
    ({"base": IDLE, "matrix": {"seeds": [1]},
      "expectations": [{"signal": "boost", "window_s": [0, 1], "min": 0}]},
     "expectations: no signal 'boost'"),
])
def test_values_are_checked_before_anything_runs(tmp_path, doc, needle):
    path = campaign(tmp_path, doc)
    with pytest.raises(UserInputError) as info:
        expand_runs(load_campaign(str(path)))
    assert str(path) in str(info.value) and needle in str(info.value), str(info.value)


def test_the_matrix_is_every_combination_and_a_case_repeating_one_is_that_run(tmp_path):
    doc = {"base": IDLE,
           "matrix": {"operating_points": {"idle": {}, "fast_idle": {"params": {"idle_speed_rpm": 700}}},
                      "faults": ["none", {"target": ["cyl1", "cyl2"], "kind": "injector_off", "start_s": 1}],
                      "seeds": [1, 2]},
           "cases": [{"operating_point": "idle", "seed": 2},
                     {"name": "two valves", "faults": [{"target": ["cyl1", "cyl5"], "kind": "injector_off",
                                                        "start_s": 1}]}]}
    runs = expand_runs(parse_campaign(doc, tmp_path / "c.yaml"))
    assert len(runs) == 2 * 3 * 2 + 1  # the first case is (idle, none, seed 2)
    assert len({r.hash for r in runs}) == len(runs)
    two = runs[-1]
    assert [f["target"] for f in two.profile["faults"]] == ["cyl1", "cyl5"]
    assert two.labels["case"] == "two valves"
    fast = [r for r in runs if r.labels.get("operating_point") == "fast_idle"]
    assert all(r.profile["params"] == {"idle_speed_rpm": 700.0} for r in fast)


def test_the_hash_is_the_specification_and_the_files_it_reads(tmp_path):
    cycle = tmp_path / "cycle.csv"
    cycle.write_text("time_s,speed_kmh\n0,0\n10,20\n")
    doc = {"base": {"cycle": "cycle.csv", "duration_s": 2}, "matrix": {"seeds": [1, 2]}}
    first = [r.hash for r in expand_runs(parse_campaign(doc, tmp_path / "c.yaml"))]
    again = [r.hash for r in expand_runs(parse_campaign(doc, tmp_path / "c.yaml"))]
    assert first == again and len(set(first)) == 2
    cycle.write_text("time_s,speed_kmh\n0,0\n10,30\n")
    changed = [r.hash for r in expand_runs(parse_campaign(doc, tmp_path / "c.yaml"))]
    assert not set(changed) & set(first)


def test_injectors_means_the_cylinders_of_each_truck(vecto):
    job = vecto / "truck_40t_declaration" / "40t_Long_Haul_Truck.vecto"
    injectors = {"target": "injectors", "kind": "injector_off", "start_s": 1}
    doc = {"base": IDLE, "matrix": {"trucks": ["v8_420kw_40t", str(job)], "faults": [injectors]}}
    runs = expand_runs(parse_campaign(doc, Path("c.yaml")))
    by_truck = {}
    for run in runs:
        by_truck.setdefault(Path(run.labels["truck"]).stem, []).append(run.labels["fault"].target)
    assert by_truck == {"v8_420kw_40t": [f"cyl{i}" for i in range(1, 9)],
                        "40t_Long_Haul_Truck": [f"cyl{i}" for i in range(1, 7)]}


def test_vecto_prefix_reads_under_the_vecto_folder(vecto, tmp_path):
    doc = {"base": {"truck": "vecto:truck_40t_declaration/40t_Long_Haul_Truck.vecto", "duration_s": 1},
           "matrix": {"seeds": [1]}}
    run = expand_runs(parse_campaign(doc, tmp_path / "c.yaml"))[0]
    assert Path(run.profile["truck"]) == vecto / "truck_40t_declaration" / "40t_Long_Haul_Truck.vecto"


@pytest.mark.parametrize(("target", "kind", "code", "limp_home"), [
    ("charge_air_pressure_bar", "short_to_ground", "P0237", True),
    ("charge_air_pressure_bar", "short_to_supply", "P0238", True),
    ("coolant_temperature_degc", "open_circuit", "P0118", False),  # the NTC's pull-up reads high
    ("pedal", "open_circuit", "P2122", True),  # pulled down: reads low
    ("pedal_redundant", "stuck", "P2138", True),  # a frozen code: the plausibility DTC
    ("cyl3", "injector_off", "P0203", False),
])
def test_the_ecu_s_designed_reaction_to_each_fault(target, kind, code, limp_home):
    reaction = expected_reaction(target, kind, None, 560.0)
    assert reaction.codes == (code,) and reaction.limp_home == limp_home
    # range checks confirm after one sample and five debounce samples at 10 ms; a frozen code after 25 more;
    # a valve check waits for the cylinder's next pulse, at most a 720 deg cycle at 90 % of idle
    bound = {"injector_off": 120 / (0.9 * 560) + 0.06, "stuck": 0.31}.get(kind, 0.06)
    assert reaction.within_s == pytest.approx(bound)
