"""The two shipped checkpoint sets: `checkpoints/` (trained under realistic sensors, the default) and
`checkpoints/ideal/` (trained on the paper's ideal-sensor datasets), found by name, and the demo's default for each
scenario preset."""
from __future__ import annotations

import pytest

from perception.learning.checkpoint import (CheckpointError, checkpoints_dir, read_checkpoint, shipped_checkpoint,
                                            shipped_names, split_shipped_name)

MODELS = ("multimodal", "b2", "b3", "b4", "b5", "b6")


def test_both_sets_hold_every_trained_model():
    names = shipped_names()
    for model in MODELS:
        assert model in names and f"ideal/{model}" in names
        assert shipped_checkpoint(model).parent == checkpoints_dir()
        assert shipped_checkpoint(f"ideal/{model}").parent == checkpoints_dir("ideal")


@pytest.mark.parametrize("model", MODELS)
def test_each_set_was_trained_under_its_sensors(model):
    """The default set was trained on a realistic dataset, the ideal set on the paper's S (made before scenarios
    had a sensors section, so its record has no `sensors` key)."""
    realistic = read_checkpoint(shipped_checkpoint(model))["training"]
    ideal = read_checkpoint(shipped_checkpoint(f"ideal/{model}"))["training"]
    assert realistic.get("sensors") == "realistic", realistic.get("dataset")
    assert ideal.get("sensors", "ideal") == "ideal" and ideal["dataset"] == "data/S"


def test_names_split_into_set_and_model():
    assert split_shipped_name("b6") == ("realistic", "b6")
    assert split_shipped_name("ideal/b6") == ("ideal", "b6")
    assert split_shipped_name("out/b6.pt") == ("realistic", "out/b6.pt")      # a path is not a set


def test_an_unknown_name_or_set_lists_what_is_shipped():
    with pytest.raises(CheckpointError, match="ideal/multimodal"):
        shipped_checkpoint("ideal/b9")
    with pytest.raises(CheckpointError, match="realistic, ideal"):
        checkpoints_dir("noisy")


def test_predictor_loads_either_set_by_name():
    from perception.predictor import Predictor

    default, ideal = Predictor.load(), Predictor.load("ideal/multimodal")
    assert default.source == str(shipped_checkpoint("multimodal"))
    assert ideal.source == str(shipped_checkpoint("ideal/multimodal"))
    assert Predictor.load("ideal/b1").name == "b1"                        # B1 has no checkpoint in either set


def test_the_demo_defaults_to_the_set_of_the_scenario_sensors():
    from recovery.prediction import DEFAULT_MODEL, default_model_for
    from sim.scenario import load_scenario

    assert default_model_for(load_scenario("cube_30cm").sensors.preset) == DEFAULT_MODEL
    assert default_model_for(load_scenario("cube_30cm_ideal").sensors.preset) == "ideal/multimodal"


def test_the_training_record_names_the_dataset_sensors():
    from perception.train import dataset_sensor_preset

    assert dataset_sensor_preset({"scenario": {"sensors": {"preset": "realistic"}}}) == "realistic"
    assert dataset_sensor_preset({"scenario": {"name": "cube_30cm"}}) == "ideal"     # made before the section
    assert dataset_sensor_preset({}) == "ideal"


def test_the_recovery_reports_which_set_a_shipped_model_came_from():
    from recovery.prediction import load_predictor

    assert load_predictor("ideal/multimodal").name == "ideal/multimodal"
    assert load_predictor().name == "multimodal" and load_predictor("b6").name == "b6"
    assert load_predictor(str(shipped_checkpoint("ideal/b3"))).name == "b3"      # a path: the model's own name
