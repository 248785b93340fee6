"""The calibrated release: the headline drop statistics of cube_30cm over 200 seeded drops (issue #2)."""
import pytest

from sim.drop_stats import drop_outcomes, summarize
from sim.scenario import load_scenario


@pytest.mark.slow
def test_cube_30cm_drop_statistics_over_200_seeded_drops():
    sc = load_scenario("cube_30cm_ideal")   # the calibration was made with the ideal sensors
    s = summarize(drop_outcomes(sc, range(200), workers=2))
    assert s["ends_outside_wrist_view"] >= 0.5          # the paper kept only drops that left the view
    assert s["left_table"] < 0.03
    assert s["not_at_rest"] == 0.0 and s["rest_time_max_s"] < 3.0
    assert 0.10 <= s["travel_median_m"] <= 0.25
