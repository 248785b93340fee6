"""Driver selection by configuration: the scenario's `driver:` section, the registry in demo.drivers, and
`python -m demo.run` refusing a driver it cannot build with one line and exit status 2."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from demo.drivers import DRIVERS, driver_for_scenario, make_driver
from devices.driver_config import DRIVER_TYPES, DriverConfig, KortexOptions, PyBulletOptions
from devices.errors import DriverError, DriverUnavailable
from sim.errors import ScenarioError
from sim.scenario import load_scenario, resolve_scenario_path, scenario_from_dict
from tests.drivers import fake_kortex

ROOT = Path(__file__).resolve().parents[2]


REAL_DEVICES = {"wrist_camera": {"type": "rtsp", "ip": "192.168.1.10",
                                  "T_flange_cam": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]]}}
"""A real rig's `devices:` section: the wrist camera only (no microphones)."""


def _scenario_file(tmp_path, driver) -> Path:
    data = yaml.safe_load(resolve_scenario_path("cube_30cm").read_text())
    data["driver"] = driver
    if isinstance(driver, dict) and driver.get("type") == "kortex":
        data["devices"] = REAL_DEVICES
    path = tmp_path / "with_driver.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_registry_and_the_schema_know_the_same_drivers():
    assert set(DRIVERS) == set(DRIVER_TYPES) == {"pybullet", "kortex"}


def test_the_default_driver_is_pybullet():
    sc = load_scenario("cube_30cm")
    assert sc.driver == DriverConfig() and sc.driver.type == "pybullet"
    assert sc.driver.options() == PyBulletOptions()
    assert scenario_from_dict(sc.to_dict()).driver == sc.driver


def test_a_kortex_section_gives_its_settings_with_defaults(tmp_path):
    sc = load_scenario(_scenario_file(tmp_path, {"type": "kortex", "ip": "10.0.0.7", "username": "operator",
                                                 "connection_inactivity_timeout_ms": 500}))
    o = sc.driver.options()
    assert isinstance(o, KortexOptions)
    assert (o.ip, o.username, o.connection_inactivity_timeout_ms) == ("10.0.0.7", "operator", 500)
    assert (o.tcp_port, o.udp_port, o.control_rate_hz) == (10000, 10001, 1000.0)


@pytest.mark.parametrize("driver, message", [
    ({"type": "ur5"}, "driver.type: 'ur5' is not a driver; valid types are pybullet, kortex"),
    ({"type": "pybullet", "ip": "192.168.1.10"}, "driver.ip: not a setting of the 'pybullet' driver"),
    ({"type": "kortex", "ipp": "192.168.1.10"}, "driver: unknown key 'ipp'; valid keys are"),
    ({"type": "kortex", "tcp_port": 70000}, r"driver.tcp_port: 70000 is out of range; valid values lie in \[1, 65535\]"),
    ({"type": "kortex", "ip": 19216811}, "driver.ip: 19216811 is not str or null"),
    ({"type": "kortex", "ip": "192.168.1.10; rm"}, "driver.ip: .* is not an address"),
    ({"type": "kortex", "control_rate_hz": 5000}, r"driver.control_rate_hz: 5000.0 is out of range"),
    ("kortex", "driver: expected a mapping with keys type, ip"),
])
def test_a_bad_driver_section_is_one_message_with_the_valid_choices(tmp_path, driver, message):
    with pytest.raises(ScenarioError, match=message) as err:
        load_scenario(_scenario_file(tmp_path, driver))
    assert "\n" not in str(err.value)


def test_the_registry_refuses_an_unknown_name_with_the_known_ones():
    with pytest.raises(DriverError, match="driver 'ur5' is not registered; valid drivers are pybullet, kortex"):
        make_driver("ur5")


def test_the_scenario_picks_the_kortex_driver_through_the_registry(tmp_path, monkeypatch):
    from devices.kortex.driver import KortexDriver

    sc = load_scenario(_scenario_file(tmp_path, {"type": "kortex", "ip": "10.0.0.7"}))
    monkeypatch.setitem(sys.modules, "kortex_api", None)
    with pytest.raises(DriverUnavailable, match="^the kortex driver needs Kinova's kortex_api"):
        driver_for_scenario(sc)
    arm = fake_kortex.FakeGen3([0.0] * 7)
    fake_kortex.install(monkeypatch, arm)
    source = object()
    driver = driver_for_scenario(sc, frame_source=source)
    assert isinstance(driver, KortexDriver) and driver.options.ip == "10.0.0.7" and driver.frame_source is source
    assert arm.calls == []                                  # building connects to nothing
    with pytest.raises(DriverError, match="none was given"):
        driver_for_scenario(load_scenario("cube_30cm"))


def test_demo_run_without_kortex_api_exits_2_with_one_line(tmp_path):
    path = _scenario_file(tmp_path, {"type": "kortex", "ip": "192.168.1.10"})
    run = subprocess.run([sys.executable, "-m", "demo.run", str(path), "--trials", "1", "--out", str(tmp_path / "o"),
                          "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: the kortex driver needs Kinova's kortex_api")
    assert "pip install" in lines[0]
    assert not (tmp_path / "o").exists()


def test_a_kortex_scenario_builds_a_real_rig_without_ground_truth(tmp_path, monkeypatch):
    """The scenario's driver and devices sections give the Kortex driver, the RTSP wrist camera (its frames are the
    driver's wrist frames) and no ground truth; building opens and connects nothing."""
    import numpy as np

    from demo.rigs import build_scenario_rig
    from devices.camera import Frame
    from devices.kortex.driver import KortexDriver
    from devices.rtsp_camera import RtspCamera

    arm = fake_kortex.FakeGen3([0.0] * 7)
    fake_kortex.install(monkeypatch, arm)
    rig = build_scenario_rig(load_scenario(_scenario_file(tmp_path, {"type": "kortex"})))
    assert isinstance(rig.driver, KortexDriver) and isinstance(rig.wrist_camera, RtspCamera)
    assert rig.ground_truth is None and rig.mics is None and rig.ceiling_camera is None
    assert rig.wrist_camera.url == "rtsp://192.168.1.10/color" and arm.calls == []
    image = np.zeros((4, 4, 3), np.uint8)
    monkeypatch.setattr(rig.wrist_camera, "latest_frame", lambda: Frame(12.5, image))
    got_image, got_time = rig.driver.frame_source()
    assert got_image is image and got_time == 12.5


def test_demo_run_on_a_real_rig_refuses_the_simulated_videos(tmp_path, monkeypatch, capsys):
    from demo.run import main

    fake_kortex.install(monkeypatch, fake_kortex.FakeGen3([0.0] * 7))
    path = _scenario_file(tmp_path, {"type": "kortex"})
    assert main([str(path), "--trials", "1", "--out", str(tmp_path / "o"), "--video", str(tmp_path / "v.mp4"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--video and --rerun render the simulated rig's cameras" in err[0]


def test_demo_run_with_an_unknown_driver_type_exits_2_with_the_known_ones(tmp_path, capsys):
    from demo.run import main

    assert main([str(_scenario_file(tmp_path, {"type": "ur5"})), "--trials", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "driver.type: 'ur5' is not a driver; valid types are pybullet, kortex" in err[0]


def test_a_password_in_the_scenario_never_reaches_its_dict(tmp_path):
    """Scenario dicts go into dataset manifests and reports; the password stays in the loaded scenario only."""
    sc = load_scenario(_scenario_file(tmp_path, {"type": "kortex", "ip": "192.168.1.10", "password": "s3cret"}))
    assert sc.driver.options().resolved_password() == "s3cret"
    data = sc.to_dict()
    assert "password" not in data["driver"] and "s3cret" not in repr(data)
    assert scenario_from_dict(data).driver.ip == "192.168.1.10"
