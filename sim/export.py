"""Writing one drop to a folder: videos, 7-channel WAV, true trajectory, contacts, a top-down plot and a summary.

Every file is written through `rig.files.atomic_output` (complete or absent, never a temporary file left, the
umask's mode). `write_drop` fills a new hidden folder beside the target and swaps it in, so a folder that held an
earlier drop holds exactly the new drop's files afterwards (no video of an earlier run beside a `--no-video`
rerun), and a failure leaves the earlier folder as it was.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from rig.files import UMASK, atomic_output, is_temp_name
from sim.errors import SimError

DROP_FILES = ("wrist.mp4", "ceiling.mp4", "audio.wav", "trajectory.csv", "contacts.csv", "path.png", "overview.png",
              "summary.json")
"""Every file a drop folder may hold (`summary.json` is always there)."""


class DropFolderError(SimError):
    """The output folder holds something other than an earlier drop, so it is not replaced."""


def save_figure(fig, path: Path) -> Path:
    """Lay out, save atomically (format from the suffix, PNG without one) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return path


def write_video(frames: np.ndarray, fps: float, path: Path) -> Path:
    """Write (T, H, W, 3) uint8 RGB frames as an MP4 (MPEG-4 part 2, OpenCV's built-in encoder)."""
    import cv2

    path = Path(path)
    with atomic_output(path) as tmp:
        h, w = frames.shape[1:3]
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise OSError(f"{path}: OpenCV could not open an MP4 writer")
        try:
            for f in frames:
                writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        finally:
            writer.release()
    return path


def write_wav(samples: np.ndarray, sample_rate: int, path: Path) -> Path:
    """Write (C, N) float32 full-scale samples as a C-channel 32-bit float WAV (samples x channels on disk)."""
    from scipy.io import wavfile

    path = Path(path)
    with atomic_output(path) as tmp:
        wavfile.write(tmp, int(sample_rate), np.ascontiguousarray(samples.T.astype(np.float32)))
    return path


def write_trajectory_csv(t_s: np.ndarray, position_m: np.ndarray, path: Path) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "x_m", "y_m", "z_m"])
        for t, p in zip(t_s, position_m):
            w.writerow([f"{t:.6f}", f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.6f}"])
    return path


def write_contacts_csv(contacts, path: Path) -> Path:
    path = Path(path)
    a = contacts.arrays()
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "x_m", "y_m", "z_m", "normal_impulse_Ns", "approach_speed_mps", "slip_speed_mps",
                    "surface", "new_contact"])
        for i in range(len(contacts)):
            p = a["position_m"][i]
            w.writerow([f"{a['t_s'][i]:.6f}", f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.6f}",
                        f"{a['normal_impulse_Ns'][i]:.6g}", f"{a['approach_speed_mps'][i]:.6g}",
                        f"{a['slip_speed_mps'][i]:.6g}", a["surface"][i], int(a["new_contact"][i])])
    return path


def plot_path(record, path: Path) -> Path:
    """Top-down PNG: table, robot base, microphone array, the object's path, impacts and the wrist camera's view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    from rig.mic_array import mic_positions_m

    sc = record.scenario
    fig, ax = plt.subplots(figsize=(7, 5.4), dpi=120)
    tx, ty = sc.table.center_xy_m
    lx, ly = sc.table.size_m
    ax.add_patch(Rectangle((tx - lx / 2, ty - ly / 2), lx, ly, fc="#e8dcc8", ec="#8a7350", lw=1.5, label="table"))
    ax.add_patch(Circle((0, 0), 0.07, fc="#555", ec="k", label="robot base"))
    view = record.true_release_camera.footprint_on_plane(0.0)
    ax.add_patch(Polygon(view, closed=True, fill=False, ec="tab:blue", lw=1.5, ls="--",
                         label="wrist camera initial view"))
    mics = mic_positions_m(sc.microphones)
    ax.plot(mics[:, 0], mics[:, 1], "k.", ms=4, label="microphones")
    xy = record.position_m[:, :2]
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:red", lw=1.2, label="object centre path")
    impacts = record.impacts
    if impacts:
        ip = np.array([i.position_m for i in impacts])
        ax.plot(ip[:, 0], ip[:, 1], "x", color="tab:orange", ms=6, label=f"impacts ({len(impacts)})")
    ax.plot(*xy[0], "o", color="tab:green", ms=6, label="release")
    ax.plot(*xy[-1], "s", color="tab:red", ms=7, label="end")
    ax.set_aspect("equal")
    pad = 0.05
    ax.set_xlim(min(tx - lx / 2, -0.1) - pad, tx + lx / 2 + pad)
    ax.set_ylim(ty - ly / 2 - pad, ty + ly / 2 + pad)
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.set_title(f"{sc.name}, seed {record.seed}: travel after first impact "
                 f"{100 * record.travel_after_first_impact_m:.1f} cm")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    return save_figure(fig, path)


def plot_overview(record, path: Path) -> Path:
    """One PNG of a drop: wrist and ceiling frames at a few times, the 7 audio channels and a spectrogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal as ssig

    rows = [("wrist", record.wrist_frames), ("ceiling", record.ceiling_frames)]
    rows = [(n, f) for n, f in rows if f is not None]
    n_cols = 5
    first = record.first_impact
    t_hit = first.t_s if first is not None else 0.25
    t_end = record.rest_time_s if record.rest_time_s is not None else record.frame_times_s[-1]
    picks = np.unique(np.searchsorted(record.frame_times_s,
                                      [0.0, 0.5 * t_hit, t_hit + 0.05, 0.5 * (t_hit + t_end), t_end]))
    picks = np.clip(picks, 0, len(record.frame_times_s) - 1)
    n_rows = len(rows) + (2 if record.audio is not None else 0)
    fig = plt.figure(figsize=(2.6 * n_cols, 2.1 * max(n_rows, 1)), dpi=100)
    gs = fig.add_gridspec(max(n_rows, 1), n_cols)
    for r, (name, frames) in enumerate(rows):
        for c, k in enumerate(picks[:n_cols]):
            ax = fig.add_subplot(gs[r, c])
            ax.imshow(frames[k])
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}  t = {record.frame_times_s[k]:.2f} s", fontsize=8)
    if record.audio is not None:
        clip = record.audio
        t = clip.times_s()
        ax = fig.add_subplot(gs[len(rows), :])
        for ch in range(clip.samples.shape[0]):
            ax.plot(t, clip.samples[ch], lw=0.4)
        for imp in record.impacts:
            ax.axvline(imp.t_s, color="k", lw=0.4, alpha=0.3)
        ax.set_xlim(t[0], t[-1])
        ax.set_ylabel("FS")
        ax.set_title("7-channel audio (full-scale units); grey lines: impacts in sim time", fontsize=8)
        ax2 = fig.add_subplot(gs[len(rows) + 1, :])
        centre = list(record.scenario.microphones.channel_order).index(0)  # channel of the centre microphone
        f, tt, S = ssig.spectrogram(clip.samples[centre], fs=clip.sample_rate, nperseg=512, noverlap=256)
        ax2.pcolormesh(tt + t[0], f / 1000, 10 * np.log10(S + 1e-14), shading="auto", cmap="magma")
        ax2.set_ylabel("kHz")
        ax2.set_xlabel("sim time (s), release at 0")
        ax2.set_title(f"spectrogram of the centre microphone (channel {centre}, dB)", fontsize=8)
    fig.suptitle(f"{record.scenario.name}, seed {record.seed}", fontsize=10)
    return save_figure(fig, path)


def drop_summary(record) -> dict:
    """JSON-ready facts of one drop."""
    first = record.first_impact
    return {
        "scenario": record.scenario.name,
        "seed": record.seed,
        "object_mass_kg": record.scenario.object.mass_kg,
        "impacts": len(record.impacts),
        "first_impact": None if first is None else {
            "t_s": first.t_s, "position_m": list(map(float, first.position_m)), "impulse_Ns": first.impulse_Ns,
            "approach_speed_mps": first.approach_speed_mps, "surface": first.surface},
        "rest_time_s": record.rest_time_s,
        "end_position_m": list(map(float, record.end_position_m)),
        "travel_after_first_impact_m": record.travel_after_first_impact_m,
        "path_length_after_first_impact_m": record.path_length_after_first_impact_m,
        "ends_outside_wrist_view": record.ends_outside_wrist_view,
        "ever_left_wrist_view": record.ever_left_wrist_view,
        "left_table": record.left_table,
        "hit_robot": record.hit_robot,
        "audio_start_time_s": None if record.audio is None else record.audio.start_time_s,
        "release": {
            "linear_velocity_mps": list(map(float, record.disturbance.linear_velocity_mps)),
            "angular_velocity_rad_s": list(map(float, record.disturbance.angular_velocity_rad_s)),
            "tilt_deg": float(np.degrees(record.disturbance.tilt_rad)),
            "yaw_deg": float(np.degrees(record.disturbance.yaw_rad)),
        },
        "T_world_wrist_camera": record.true_release_camera.T_world_cam.tolist(),
        "sensors": _sensors_summary(record),
        "timings_s": record.timings_s,
    }


def _sensors_summary(record) -> dict:
    """The sensor preset and the main values `realistic` drew (`sim.realism.draw.SensorDraw`)."""
    d = record.realism
    if d is None:
        return {"preset": "ideal"}
    return {"preset": "realistic", "noise_level_dba": d.audio.noise_level_dba, "rt60_s": d.audio.rt60_s,
            "room_size_m": list(d.audio.room_size_m), "mic_gain_db": d.audio.mic_gain_db.tolist(),
            "mic_phase_deg": d.audio.mic_phase_deg.tolist(), "av_offset_s": d.camera.av_offset_s,
            "jpeg_quality": d.camera.jpeg_quality, "exposure_s": d.camera.exposure_s,
            "calibration_error_px": d.camera.calibration_error_px,
            "T_world_wrist_camera_believed": record.release_camera.T_world_cam.tolist(),
            "lost_frames": [int(k) for k in record.lost_frames], "table_material": d.physics.table_material,
            "finger_opening_speed_mps": d.physics.finger_opening_speed_mps}


def check_drop_folder(out_dir: Path) -> None:
    """Refuse an output folder that `write_drop` would not replace: one holding anything but an earlier drop's files.

    Raises:
        DropFolderError: a file where the folder should be, or a folder with other contents (named).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DropFolderError(f"{out}: is a file; give a folder for the drop's files")
    if not out.is_dir():
        return
    others = sorted(p.name for p in out.iterdir() if p.name not in DROP_FILES and not is_temp_name(p.name))
    if others or (any(out.iterdir()) and not (out / "summary.json").is_file()):
        what = ", ".join(others[:4]) or "drop files without a summary.json"
        raise DropFolderError(f"{out}: holds other files ({what}); give a new or empty folder, or an earlier drop's "
                              "folder (which is replaced)")


def write_drop(record, out_dir: Path) -> list[Path]:
    """Write every file of one drop into `out_dir`, replacing an earlier drop there (`check_drop_folder`).

    The files go into a hidden sibling folder first, which then takes the folder's place: on any failure the
    earlier folder is left as it was and the new one removed.

    Returns:
        The files written, at their final paths.
    """
    out = Path(out_dir)
    check_drop_folder(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    new = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        os.chmod(new, 0o777 & ~UMASK)                 # mkdtemp makes it private; a folder's mode under the umask
        names = []
        fps = record.scenario.wrist_camera.fps
        if record.wrist_frames is not None:
            names.append(write_video(record.wrist_frames, fps, new / "wrist.mp4").name)
        if record.ceiling_frames is not None:
            names.append(write_video(record.ceiling_frames, record.scenario.ceiling_camera.fps,
                                     new / "ceiling.mp4").name)
        if record.audio is not None:
            names.append(write_wav(record.audio.samples, record.audio.sample_rate, new / "audio.wav").name)
        names.append(write_trajectory_csv(record.t_s, record.position_m, new / "trajectory.csv").name)
        names.append(write_contacts_csv(record.contacts, new / "contacts.csv").name)
        names.append(plot_path(record, new / "path.png").name)
        names.append(plot_overview(record, new / "overview.png").name)
        with atomic_output(new / "summary.json") as tmp:
            tmp.write_text(json.dumps(drop_summary(record), indent=2))
        names.append("summary.json")
        _swap_in(new, out)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    return [out / n for n in names]


def _swap_in(new: Path, out: Path) -> None:
    """Put folder `new` at `out`, deleting what was there only once `new` is in place (else it is put back)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
        os.replace(out, old / out.name)
    try:
        os.replace(new, out)
    except BaseException:
        if old is not None:
            os.replace(old / out.name, out)
            old.rmdir()
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
