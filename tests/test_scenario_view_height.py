"""The scenario key recovery.view_height_m: default 0.30 m, validated like every other key, read by the evaluation."""
from __future__ import annotations

import pytest
import yaml

from sim.errors import ScenarioError
from sim.scenario import Scenario, load_scenario, scenario_from_dict


def _write(tmp_path, data):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_default_and_bundled_scenarios():
    assert Scenario().recovery.view_height_m == 0.30
    for name in ("cube_30cm", "cube_35cm", "prism_30cm"):
        assert load_scenario(name).recovery.view_height_m == pytest.approx(0.30)


def test_a_given_height_is_kept_and_round_trips(tmp_path):
    s = load_scenario(_write(tmp_path, {"name": "v", "recovery": {"view_height_m": 0.42}}))
    assert s.recovery.view_height_m == pytest.approx(0.42)
    assert scenario_from_dict(s.to_dict()).recovery.view_height_m == pytest.approx(0.42)


@pytest.mark.parametrize("value, words", [
    ("high", ["recovery.view_height_m", "number"]),
    (True, ["recovery.view_height_m"]),
    (0.05, ["recovery.view_height_m", "range"]),
    (2.0, ["recovery.view_height_m", "range"]),
    (float("nan"), ["recovery.view_height_m", "finite"]),
    ([0.3], ["recovery.view_height_m"]),
])
def test_bad_values_name_the_key(tmp_path, value, words):
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, {"recovery": {"view_height_m": value}}))
    for w in words:
        assert w in str(err.value)


def test_unknown_key_in_the_section_names_it_and_the_valid_ones(tmp_path):
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, {"recovery": {"view_hieght_m": 0.3}}))
    msg = str(err.value)
    assert "view_hieght_m" in msg and "view_height_m" in msg and "valid keys" in msg
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, {"recovery": 0.3}))
    assert "recovery" in str(err.value)
