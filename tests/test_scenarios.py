"""Scenario files load; bad scenarios fail with one clear message naming the key; CLIs exit with status 2."""
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sim.errors import ScenarioError
from sim.scenario import Scenario, load_scenario, scenarios_dir

BUNDLED = sorted(scenarios_dir().glob("*.yaml"))


def test_the_three_paper_scenarios_are_bundled():
    assert {p.stem for p in BUNDLED} >= {"cube_30cm", "cube_35cm", "prism_30cm"}


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_every_scenario_file_loads(path):
    sc = load_scenario(path)
    assert isinstance(sc, Scenario)
    assert sc.name == path.stem
    # Loading by bundled name finds the same file.
    assert load_scenario(path.stem) == sc


def test_paper_values():
    assert load_scenario("cube_30cm").release.height_m == 0.30
    assert load_scenario("cube_35cm").release.height_m == 0.35
    prism = load_scenario("prism_30cm")
    assert prism.object.shape == "prism"
    cube = load_scenario("cube_30cm")
    assert 0.016 <= cube.object.mass_kg <= 0.020          # 3 cm of wood at 600-750 kg/m^3
    assert prism.object.mass_kg == pytest.approx(cube.object.mass_kg / 2)


def _write(tmp_path, data) -> Path:
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize("data, words", [
    ({"name": "x", "objekt": {}}, ["objekt", "valid keys", "object"]),
    ({"object": {"shape": "sphere"}}, ["object.shape", "'cube'", "'prism'"]),
    ({"object": {"size_m": "big"}}, ["object.size_m", "number"]),
    ({"release": {"height_m": -0.3}}, ["release.height_m", "range"]),
    ({"release": {"xy_m": [0.5]}}, ["release.xy_m", "2 elements"]),
    ({"physics": {"solver_iterations": 2.5}}, ["physics.solver_iterations", "integer"]),
    ({"wrist_camera": {"width": 300, "height": 240}}, ["wrist_camera", "320x240"]),
    ({"release": {"xy_m": [0.5, 0.9]}}, ["release.xy_m", "off the table"]),
    ({"physics": {"time_step_s": float("nan")}}, ["physics.time_step_s", "finite"]),
    ({"table": {"size_m": [1.6, 1.0]}}, ["audio.impact.table", "table.size_m"]),
    ({"table": {"size_m": [1.0, 1.0]}}, ["table.size_m", "1.2 m minimum"]),
    ({"audio": {"rt60": 0.3}}, ["audio", "rt60", "valid keys"]),
    ({"robot": "gen4"}, ["robot", "'gen4'", "gen3"]),
    ({"physics": {"time_step_s": 0.01}, "wrist_camera": {"fps": 60.0}, "ceiling_camera": {"fps": 60.0}},
     ["physics.time_step_s", "frame period"]),
    ({"audio": {"clock": {"lead_range_s": [0.3, 0.1]}}}, ["audio.clock.lead_range_s", "exceeds"]),
    ({"microphones": {"channel_order": [0, 0, 1, 2, 3, 4, 5]}}, ["microphones.channel_order", "permutation"]),
    ({"markers": {"centres_xy_m": [[0.4, 0.0]] * 4}}, ["markers.centres_xy_m", "boards 0 at (0.4, 0.0)"]),
])
def test_bad_scenarios_name_the_key_and_the_choices(tmp_path, data, words):
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, data))
    for w in words:
        assert w in str(err.value)


def test_missing_scenario_lists_the_bundled_ones():
    with pytest.raises(ScenarioError) as err:
        load_scenario("no_such_scenario")
    assert "cube_30cm" in str(err.value)


def test_cli_turns_a_bad_scenario_into_one_line_and_status_2(tmp_path):
    bad = _write(tmp_path, {"object": {"shape": "sphere"}})
    proc = subprocess.run([sys.executable, "-m", "sim.drop", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and "object.shape" in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()
