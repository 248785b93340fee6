"""The drop through the rig's interfaces: the generic drop command's timing over fake devices, and the simulated rig
giving the same observation and the same outcomes as the simulator's drop record read directly."""
from __future__ import annotations

import numpy as np
import pytest

from devices.camera import CameraError, FrameClip, HandEyePose, check_pose
from devices.microphones import AudioClip, MicrophoneError
from devices.rig import CaptureWindow, Rig
from rig.seeds import block
from tests.fake_devices import FakeCamera, FakeClock, FakeDriver, FakeMics

CI = block("ci").seeds(10)


def _fake_rig(offset_s=0.0, av_offset_s=0.0, lead=0.1):
    from robots.description import load_robot_description

    clock = FakeClock()
    driver = FakeDriver(load_robot_description("gen3"), clock)
    cam, mics = FakeCamera(clock), FakeMics(clock, offset_s)
    win = CaptureWindow(duration_s=1.0, fps=30.0, audio_duration_s=1.2, audio_lead_s=lead, pre_trigger_s=0.2)
    return Rig(driver, cam, mics, win, clock=clock, av_offset_s=av_offset_s), clock, driver, cam, mics


def test_the_drop_command_opens_the_gripper_inside_the_recordings_and_cuts_the_window():
    rig, clock, driver, cam, mics = _fake_rig(lead=0.1)
    with rig:
        rig.prepare(0)
        mics.event_s = clock.t + 0.2 + 0.35       # an impact 0.35 s after the release (pre-trigger 0.2 s)
        cap = rig.drop()
    assert len(driver.opened_at) == 1 and cap.release_time_s == pytest.approx(driver.opened_at[0])
    assert len(cap.wrist) == 30 and cap.ceiling is None
    assert cap.wrist.times_s[0] == pytest.approx(0.0, abs=0.5 / 30) and cap.wrist.times_s[0] >= -0.5 / 30
    np.testing.assert_allclose(np.diff(cap.wrist.times_s), 1 / 30, atol=1e-9)
    # each frame's pixel encodes its index since the camera started: its true time is the stamp
    k = cap.wrist.images[:, 0, 0, 0].astype(int)
    true_t = (cam.t0 + k / 30.0) - cap.release_time_s
    np.testing.assert_allclose(cap.wrist.times_s, true_t, atol=1e-9)
    a = cap.audio
    assert a.start_time_s == -0.1 and a.samples.shape == (7, int(1.2 * 48000))
    peak = int(np.argmax(a.samples[0]))
    assert a.start_time_s + peak / 48000 == pytest.approx(0.35, abs=1 / 48000)


def test_the_sync_offset_moves_the_audio_onto_the_video_clock():
    rig, clock, driver, cam, mics = _fake_rig(offset_s=0.03, av_offset_s=0.03)
    with rig:
        mics.event_s = clock.t + 0.2 + 0.5
        cap = rig.drop()
    peak = int(np.argmax(cap.audio.samples[0]))
    assert cap.audio.start_time_s + peak / 48000 == pytest.approx(0.5, abs=1 / 48000)
    rig, clock, driver, cam, mics = _fake_rig(offset_s=0.03, av_offset_s=0.0)   # uncorrected: 30 ms late
    with rig:
        mics.event_s = clock.t + 0.2 + 0.5
        cap = rig.drop()
    assert cap.audio.start_time_s + int(np.argmax(cap.audio.samples[0])) / 48000 == pytest.approx(0.53, abs=1e-4)


def test_a_recording_too_short_for_the_window_is_a_typed_error():
    clip = FrameClip(np.arange(10) / 30.0, np.zeros((10, 2, 2, 3), np.uint8))
    with pytest.raises(CameraError, match="10 frames"):
        clip.window(0.0, 30)
    a = AudioClip(0.0, np.zeros((7, 4800)))
    with pytest.raises(MicrophoneError, match="not inside"):
        a.window(-0.1, 0.05)
    with pytest.raises(MicrophoneError, match="channels first"):
        AudioClip(0.0, np.zeros((4800, 7)))
    with pytest.raises(CameraError, match="increase"):
        FrameClip(np.zeros(3), np.zeros((3, 2, 2, 3), np.uint8))


def test_hand_eye_pose_is_the_kinematics_times_the_calibration():
    rng = np.random.default_rng(1)
    def random_pose():
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        q *= np.sign(np.linalg.det(q))
        T = np.eye(4); T[:3, :3] = q; T[:3, 3] = rng.normal(size=3)
        return T
    X, F = random_pose(), random_pose()
    T = HandEyePose(lambda: F, X)()
    point_cam = np.array([0.01, -0.02, 0.3, 1.0])
    np.testing.assert_allclose(T @ point_cam, F @ (X @ point_cam), atol=1e-12)
    bad = X.copy(); bad[0, 0] += 0.1
    with pytest.raises(CameraError, match="rigid"):
        check_pose(bad, "X")


# --- the simulated rig --------------------------------------------------------------------------------------------
def _old_way_observation(world, seed):
    """The trial before the rig existed: the drop record's frames and audio read straight from the simulator."""
    from demo.trial import robot_calibration
    from recovery.drop_observation import observe_drop
    from recovery.moves import Kinematics
    from sim.episode_drop import run_episode_drop
    from sim.pybullet_arm import PyBulletDriver

    driver = PyBulletDriver(world)
    record = run_episode_drop(world, seed)
    driver.connect()
    driver.wait(world.scenario.audio.duration_s - world.time_s)
    q = driver.joint_state().positions_rad
    release_xy = Kinematics(world.robot, driver.envelope).frame_xy_m(q, world.robot.grasp_frame)
    calib = robot_calibration(world.scenario, record.release_camera, record.ceiling_camera)
    obs = observe_drop(record.wrist_frames, record.frame_times_s, record.audio.samples, record.audio.sample_rate,
                       calib, release_xy)
    driver.disconnect()
    return obs, record


def test_the_sim_rig_gives_the_observation_of_the_drop_record():
    """Same seeds, same arrays: the rig's capture path changes nothing in what the robot observes."""
    from demo.trial import TrialRunner
    from recovery.prediction import load_predictor
    from sim.scenario import load_scenario
    from sim.world import DropWorld

    sc = load_scenario("cube_30cm")
    seeds = [CI[0], CI[2]]
    with DropWorld(sc) as world:
        old = [_old_way_observation(world, s) for s in seeds]
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        for seed, (ref, record) in zip(seeds, old):
            result = runner.run(seed)
            obs, cap = runner.last_observation, runner.last_capture
            for name in ("wrist_track_px", "frame_times_s", "audio", "observed_px", "release_xy_m"):
                assert np.array_equal(getattr(obs, name), getattr(ref, name), equal_nan=True), f"{seed} {name}"
            assert obs.lost == ref.lost and obs.last_seen_frame == ref.last_seen_frame
            np.testing.assert_array_equal(obs.calibration.wrist_camera.T_world_cam,
                                          ref.calibration.wrist_camera.T_world_cam)
            np.testing.assert_array_equal(cap.wrist.images, record.wrist_frames)
            np.testing.assert_array_equal(cap.ceiling.images, record.ceiling_frames)
            assert cap.audio.start_time_s == record.audio.start_time_s
            np.testing.assert_array_equal(result.true_end_xy_m, record.end_position_m[:2])
            assert result.outcome == "grasped" and result.table_contact_steps == 0


def test_a_rig_without_ground_truth_reports_what_it_could_not_verify():
    from demo.report import build_report, summary_table
    from demo.trial import TrialRunner
    from recovery.prediction import load_predictor
    from sim.scenario import load_scenario

    sc = load_scenario("cube_30cm")
    with TrialRunner(sc, load_predictor("search-only")) as runner:
        verified = runner.run(CI[1])
        runner.rig.ground_truth = None              # as on a real arm
        unverified = runner.run(CI[1])
    assert verified.outcome == "grasped"
    assert unverified.outcome == "grasped_unverified"
    entry = unverified.report_entry()
    assert entry["end_error_cm"] is None and entry["true_end_xy_m"] is None
    assert "end_error_cm" in unverified.extra["unverified"]
    np.testing.assert_array_equal(unverified.predicted_end_xy_m, verified.predicted_end_xy_m)   # same drop
    report = build_report("cube_30cm", "search-only", [verified, unverified])
    assert report["success_rate"] == 0.5
    assert "grasped, not verified (no ground truth)  1" in summary_table(report, [verified, unverified])


def test_a_failing_release_stops_the_recordings_and_propagates_the_driver_error():
    from devices.errors import DriverError

    rig, clock, driver, cam, mics = _fake_rig()

    def jammed():
        raise DriverError("gripper fault")

    driver.open_gripper = jammed
    with rig:
        with pytest.raises(DriverError, match="gripper fault"):
            rig.drop()
    assert cam._frames is None and mics._start is None          # both stopped


def test_the_sim_wrist_camera_pose_is_forward_kinematics_times_the_mount():
    from sim.rig import build_sim_rig
    from sim.scenario import load_scenario
    from sim.world import drop_seeds

    rig = build_sim_rig(load_scenario("cube_30cm"))
    try:
        w = rig.world
        w.prepare_release(drop_seeds(0)[0])
        w.set_arm(w.release_q + np.array([0.1, -0.05, 0.2, 0.1, -0.3, 0.2, 0.4]), w.robot.finger_open_m)
        np.testing.assert_allclose(rig.wrist_camera.pose(), w.wrist_camera().T_world_cam, atol=1e-9)
        assert rig.wrist_camera.model().intrinsics == w.wrist_camera().intrinsics
        np.testing.assert_array_equal(rig.ceiling_camera.pose(), w.ceiling_camera.T_world_cam)
    finally:
        rig.close()


def test_a_capture_window_keeps_a_stream_that_lost_frames_and_refuses_one_that_stopped():
    """Frame stamps on a 1 ms grid (30 fps), as the simulated and real streams give them: the window takes the
    frames of its periods, lost ones stay missing; a stream that stopped early is refused."""
    t = np.round(np.arange(-6, 90) / 30.0, 3)
    images = np.zeros((len(t), 2, 2, 3), np.uint8)
    full = FrameClip(t, images).window(0.0, 90)
    assert len(full) == 90 and full.times_s[0] == 0.0 and full.times_s[-1] == t[-1]
    keep = np.ones(len(t), bool)
    keep[[20, 50, len(t) - 1]] = False            # two lost inside, the last one lost too
    lossy = FrameClip(t[keep], images[keep]).window(0.0, 90)
    assert len(lossy) == 87 and lossy.times_s[0] == 0.0
    with pytest.raises(CameraError, match="holds 80 frames from t = 0.000 s, 90 are needed"):
        FrameClip(t[:6 + 80], images[:6 + 80]).window(0.0, 90)      # stopped 10 periods early
