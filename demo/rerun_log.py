"""Optional: the demo's episodes as a Rerun recording (`--rerun PATH.rrd`; needs the `rerun` extra, rerun-sdk).

One recording per run, written to the .rrd file; each trial lives under `trial/<seed>/` on the `sim_time` timeline
(seconds since that trial's release):

- `world/table`, `world/base_keepout`: the table top and the keep-out circle (static per trial);
- `world/arm`: the arm as a line through its joint axes to the grasp frame, `world/object`: the object's box, both at
  every capture (the drop's frames, then every 1/10 s of the recovery);
- `wrist`, `ceiling`: both camera streams (JPEG-compressed);
- `audio/ch<k>`: the 7 microphone channels as a 1 kHz envelope (largest |sample| per millisecond);
- `world/true_path`, `world/predicted_path`, `world/true_end`, `world/predicted_end`: the true path of the drop and
  the prediction on the table;
- `events`: every recovery event as a text line at its time.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

AUDIO_ENVELOPE_HZ = 1000.0


class RerunLog:
    """A Rerun recording written to `path`.

    Raises:
        ImportError: rerun-sdk is not installed (`demo.run` checks first and exits 2 with the install command).
    """

    def __init__(self, path, scenario):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.scenario = scenario
        self.rec = rr.RecordingStream("dropfind")
        self.rec.save(str(self.path))

    def _log(self, entity: str, item) -> None:
        self.rr.log(entity, item, recording=self.rec)

    def _at(self, t_s: float) -> None:
        self.rr.set_time("sim_time", duration=float(t_s), recording=self.rec)

    def log_trial(self, runner, result, frames) -> None:
        """Log one finished trial: its captures (`demo.video.Capture`), drop record, prediction and events."""
        rr, sc = self.rr, self.scenario
        p = f"trial/{result.seed}"
        rest = runner.rest_height_m
        self._at(0.0)
        t = sc.table
        self._log(f"{p}/world/table", rr.Boxes3D(centers=[[*t.center_xy_m, -t.thickness_m / 2]],
                                                 half_sizes=[[t.size_m[0] / 2, t.size_m[1] / 2, t.thickness_m / 2]],
                                                 colors=[[184, 158, 122]]))
        a = np.linspace(0, 2 * np.pi, 65)
        r = sc.recovery.base_keepout_radius_m
        self._log(f"{p}/world/base_keepout", rr.LineStrips3D([np.column_stack([r * np.cos(a), r * np.sin(a),
                                                                               np.zeros_like(a)])],
                                                             colors=[[128, 128, 128]]))
        half = runner.world.geometry.vertices_m.max(axis=0)
        for cap in frames:
            self._at(cap.time_s)
            self._log(f"{p}/wrist", rr.Image(cap.wrist).compress(jpeg_quality=80))
            self._log(f"{p}/ceiling", rr.Image(cap.ceiling).compress(jpeg_quality=80))
            self._log(f"{p}/world/arm", rr.LineStrips3D([cap.arm_points_m], colors=[[60, 60, 200]], radii=[0.02]))
            self._log(f"{p}/world/object", rr.Boxes3D(centers=[cap.object_position_m], half_sizes=[half],
                                                      quaternions=[rr.Quaternion(xyzw=cap.object_quaternion_xyzw)],
                                                      colors=[[204, 13, 13]]))
        record = runner.last_record
        if record is not None and record.audio is not None:
            clip = record.audio
            block = max(1, int(round(clip.sample_rate / AUDIO_ENVELOPE_HZ)))
            n = clip.samples.shape[1] // block
            env = np.abs(clip.samples[:, :n * block]).reshape(7, n, block).max(axis=2)
            times = clip.start_time_s + (np.arange(n) + 0.5) * block / clip.sample_rate
            for k in range(env.shape[0]):
                rr.send_columns(f"{p}/audio/ch{k}", indexes=[rr.TimeColumn("sim_time", duration=times)],
                                columns=rr.Scalars.columns(scalars=env[k].astype(np.float64)), recording=self.rec)
        self._at(0.0)
        if result.true_path_xy_m is not None:
            path = np.column_stack([result.true_path_xy_m, np.full(len(result.true_path_xy_m), rest)])
            self._log(f"{p}/world/true_path", rr.LineStrips3D([path], colors=[[0, 170, 0]]))
        if result.predicted_path_xy_m is not None:
            pred = np.column_stack([result.predicted_path_xy_m, np.full(len(result.predicted_path_xy_m), rest)])
            self._log(f"{p}/world/predicted_path", rr.LineStrips3D([pred], colors=[[0, 90, 255]]))
        self._log(f"{p}/world/true_end", rr.Points3D([[*result.true_end_xy_m, rest]], colors=[[0, 170, 0]],
                                                     radii=[0.01]))
        self._log(f"{p}/world/predicted_end", rr.Points3D([[*result.predicted_end_xy_m, rest]],
                                                          colors=[[0, 90, 255]], radii=[0.01]))
        for e in result.recovery.events:
            self._at(e.sim_time_s)
            text = e.readable()
            level = "WARN" if e.name == "ask_for_help" else "INFO"
            self._log(f"{p}/events", rr.TextLog(text, level=level))

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec = None


__all__ = ["RerunLog"]
