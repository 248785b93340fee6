"""The real-sensor devices over fakes (no network, no sound card): the RTSP camera's reader thread and stamps, the
microphones' ring buffer and callback-driven capture, the missing-`sounddevice` error, the latency helper."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from devices.camera import CameraError
from devices.microphones import MicrophoneError
from devices.rtsp_camera import RtspCamera, measure_latency_s, rtsp_url
from devices.sounddevice_mics import RingBuffer, SoundDeviceMicArray
from rig.cameras import Intrinsics, look_down_pose

K = Intrinsics.from_hfov(8, 6, np.radians(60))


class FakeCapture:
    """cv2.VideoCapture's surface: `read` blocks for one frame period and returns BGR frames numbered in blue."""

    def __init__(self, n_frames=30, period_s=0.005, shape=(6, 8, 3), opened=True):
        self.n, self.period, self.shape, self.opened = n_frames, period_s, shape, opened
        self.k = 0
        self.released = False

    def isOpened(self):
        return self.opened

    def read(self):
        if self.k >= self.n:
            return False, None
        time.sleep(self.period)
        img = np.zeros(self.shape, np.uint8)
        img[..., 0] = self.k            # blue in BGR
        img[..., 2] = 200               # red in BGR
        self.k += 1
        return True, img

    def release(self):
        self.released = True


def _camera(cap, latency_s=0.0, clock=time.monotonic):
    return RtspCamera(rtsp_url("192.168.1.10"), K, lambda: look_down_pose([0, 0, 1]), latency_s=latency_s,
                      clock=clock, capture_factory=lambda url: cap)


def test_the_rtsp_camera_records_rgb_frames_stamped_on_arrival_minus_latency():
    cap = FakeCapture(n_frames=40)
    cam = _camera(cap, latency_s=0.07)
    assert cam.url == "rtsp://192.168.1.10/color"
    cam.open()
    try:
        while cap.k < 5:
            time.sleep(0.001)
        t_start = time.monotonic()
        cam.start_recording()
        while cap.k < 25:
            time.sleep(0.001)
        clip = cam.stop_recording()
        t_stop = time.monotonic()
    finally:
        cam.close()
    assert cap.released
    assert 15 <= len(clip) <= 21
    assert np.all(clip.images[..., 0] == 200) and np.all(clip.images[..., 2] == clip.images[:, :1, :1, 2])  # RGB
    idx = clip.images[:, 0, 0, 2].astype(int)
    assert np.all(np.diff(idx) == 1)                                   # no frame lost or repeated
    assert np.all(clip.times_s >= t_start - 0.07 - 0.006) and np.all(clip.times_s <= t_stop - 0.07)
    np.testing.assert_allclose(np.median(np.diff(clip.times_s)), 0.005, atol=0.003)


def test_the_rtsp_camera_reports_a_dead_or_wrong_stream():
    with pytest.raises(CameraError, match="cannot open"):
        _camera(FakeCapture(opened=False)).open()
    cam = _camera(FakeCapture(n_frames=2))
    cam.open()
    time.sleep(0.05)
    with pytest.raises(CameraError, match="stopped delivering"):
        cam.latest_frame()
    cam.close()
    cam = _camera(FakeCapture(shape=(10, 8, 3)))
    cam.open()
    time.sleep(0.05)
    with pytest.raises(CameraError, match="8x10 frames"):
        cam.latest_frame()
    cam.close()


def test_the_latency_helper_measures_a_known_delay():
    """A fake camera that shows the light `delay` after it is switched on: the helper returns that delay."""
    delay = 0.04
    state = {"on_at": None}

    class LitCapture(FakeCapture):
        def read(self):
            time.sleep(0.002)
            on = state["on_at"] is not None and time.monotonic() - state["on_at"] >= delay
            return True, np.full(self.shape, 255 if on else 0, np.uint8)

    def show(on):
        state["on_at"] = time.monotonic() if on else None

    cam = _camera(LitCapture())
    cam.open()
    try:
        measured = measure_latency_s(cam, show, trials=3, settle_s=0.02)
    finally:
        cam.close()
    assert delay <= measured < delay + 0.015


def test_the_ring_buffer_keeps_the_newest_samples_with_their_times():
    ring = RingBuffer(capacity=1000, sample_rate=1000)
    blocks = [np.arange(k * 300, (k + 1) * 300)[:, None] * np.ones((1, 7)) for k in range(4)]
    for k, b in enumerate(blocks):
        ring.write(b, start_time_s=10.0 + 0.3 * k)
    clip = ring.read()
    assert clip.samples.shape == (7, 1000)
    np.testing.assert_array_equal(clip.samples[3], np.arange(200, 1200))       # the last 1000 of 1200
    assert clip.start_time_s == pytest.approx(10.2)                            # sample 200 at 10.0 + 0.2 s
    with pytest.raises(MicrophoneError, match="no audio"):
        RingBuffer(10).read()


class FakeStream:
    """sounddevice.InputStream's surface: a thread calls the callback with 10 ms blocks of a ramp."""

    instances = []

    def __init__(self, device, channels, samplerate, dtype, blocksize, callback, status=None):
        assert channels == 7 and samplerate == 48000 and dtype == "float32"
        self.callback, self.blocksize, self.status = callback, blocksize, status
        self._stop = threading.Event()
        self.n = 0
        FakeStream.instances.append(self)

    def start(self):
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            block = (self.n + np.arange(self.blocksize))[:, None] * np.ones((1, 7), np.float32) / 1e6
            info = type("T", (), {"inputBufferAdcTime": 50.0 + self.n / 48000})()
            self.callback(block, self.blocksize, info, self.status)
            self.n += self.blocksize
            time.sleep(0.002)

    def stop(self):
        self._stop.set()
        self.thread.join()

    def close(self):
        pass


def test_the_microphones_capture_a_pre_trigger_clip_from_the_callback():
    mics = SoundDeviceMicArray(buffer_s=0.5, blocksize=480, stream_factory=FakeStream)
    mics.start()
    while FakeStream.instances[-1].n < 48000:          # 1 s of audio through a 0.5 s ring
        time.sleep(0.005)
    clip = mics.stop()
    n = FakeStream.instances[-1].n
    assert clip.samples.shape == (7, 24000)
    np.testing.assert_allclose(clip.samples[0] * 1e6, np.arange(n - 24000, n), atol=0.06)   # float32 rounding
    assert clip.start_time_s == pytest.approx(50.0 + (n - 24000) / 48000, abs=1e-9)
    window = clip.window(clip.start_time_s + 0.1, 0.2)          # the rig's cut keeps the exact sample times
    assert window.samples[0, 0] * 1e6 == pytest.approx(n - 24000 + 4800, abs=0.06)


def test_an_overflowing_stream_is_an_error():
    def factory(**kw):
        return FakeStream(status="input overflow", **kw)

    mics = SoundDeviceMicArray(buffer_s=0.1, stream_factory=factory)
    mics.start()
    time.sleep(0.02)
    with pytest.raises(MicrophoneError, match="overflowed"):
        mics.stop()


def test_without_sounddevice_the_array_says_how_to_install_it():
    code = ("import sys; sys.modules['sounddevice'] = None\n"
            "from devices.sounddevice_mics import SoundDeviceMicArray\n"
            "from devices.microphones import MicrophoneError\n"
            "try:\n    SoundDeviceMicArray().start()\nexcept MicrophoneError as e:\n    print(e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "pip install sounddevice" in r.stdout and r.stdout.count("\n") == 1


def test_the_devices_section_is_checked_when_the_scenario_loads_and_a_missing_sounddevice_is_one_clear_error():
    """The scenario's `devices:` section names the real rig's sensors: unknown types and keys name the valid ones
    when the scenario loads, the simulated rig takes none, and asking for sounddevice (not installed here, and
    blocked in case it is) fails before any device opens."""
    code = r'''
import sys
sys.modules["sounddevice"] = None
import numpy as np
from demo.rigs import real_sensors_from_config
from devices.errors import DeviceError
from sim.errors import ScenarioError
from sim.scenario import load_scenario, scenario_from_dict
base = load_scenario("cube_30cm").to_dict()
kortex = {"type": "kortex", "ip": "192.168.1.10"}
cam = {"type": "rtsp", "ip": "192.168.1.10", "T_flange_cam": np.eye(4).tolist()}
def scenario(driver, devices):
    return scenario_from_dict({**base, "driver": driver, "devices": devices})
for driver, section in ((kortex, {"wrist_camera": {**cam, "type": "usb"}}),
                        (kortex, {"wrist_camera": cam, "microphones": {"type": "none", "rate": 1}}),
                        (kortex, {"wrist_camera": cam, "lidar": {}}),
                        (kortex, {"wrist_camera": {**cam, "T_flange_cam": np.diag([1, 1, -1, 1]).tolist()}}),
                        (kortex, {}),
                        ({"type": "pybullet"}, {"wrist_camera": cam})):
    try:
        scenario(driver, section)
        print("accepted")
    except ScenarioError as e:
        print(e)
try:
    real_sensors_from_config(scenario(kortex, {"wrist_camera": cam, "microphones": {"type": "sounddevice"}}).devices,
                             scenario(kortex, {"wrist_camera": cam}), lambda: np.eye(4))
    print("accepted")
except DeviceError as e:
    print(e)
sc = scenario(kortex, {"wrist_camera": cam, "av_offset_s": 0.02})
camera, mics, offset = real_sensors_from_config(sc.devices, sc, lambda: np.eye(4))
print(camera.url, mics, offset, camera.intrinsics.width)
'''
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    lines = [l for l in r.stdout.splitlines() if not l.startswith("argv")]
    assert r.returncode == 0, r.stderr[-2000:]
    assert "devices.wrist_camera.type" in lines[0] and "'rtsp'" in lines[0]
    assert "unknown key 'rate'" in lines[1] and "valid keys are buffer_s, device, type" in lines[1]
    assert "unknown key 'lidar'" in lines[2]
    assert "T_flange_cam: not a rigid transform" in lines[3]
    assert "devices.wrist_camera" in lines[4] and "needs its wrist camera" in lines[4]
    assert "remove the devices section" in lines[5]
    assert "pip install sounddevice" in lines[6]
    assert lines[7].startswith("rtsp://192.168.1.10/color None 0.02 ")
