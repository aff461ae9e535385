"""Fan-out of a run's records to its outputs: CSV files always, the MCAP log and rerun on request.

The MCAP log's Foxglove views (image annotations, 3D scene) are visualisation derived from the
JSON channels: they are drawn every `views_every_frames` frames (`process` passes its image rate,
so annotations sit on the logged images; left unset, once per observation, `views_every_for`).
Every record a replay or a downstream stage reads is logged for every frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2

from pipeline.csv_sinks import PushesCsv, TimelineCsv, TracksCsv
from pipeline.downstream import StepOutput
from pipeline.errors import InputError
from pipeline.records import ArenaCalibration, Detection
from pipeline.video import VideoFrame

JPEG_QUALITY = 80


def views_every_for(fps: float, rate_hz: float) -> int:
    """Frames between drawn views at one per observation: round(fps / rate_hz), at least 1."""
    if not (fps > 0 and rate_hz > 0):
        return 1
    return max(1, int(round(fps / rate_hz)))


class RunSinks:
    def __init__(
        self,
        out_dir: Path,
        *,
        write_mcap: bool,
        log_images_every: int,
        rerun_spawn: bool,
        rrd_path: Path | None,
        run_info: dict,
        config: dict,
        model_info: dict,
        arena: ArenaCalibration,
        feature_names: list[str],
        views_every_frames: int | None = None,
    ) -> None:
        """`config` is the full effective configuration (PipelineConfig.to_dict()); `run_info` says
        what produced the run (command, input, arena size, fps); both go to the log's /config message,
        `run_info` with the `views_every_frames` used (None: `views_every_for` the run's fps and
        the observation rate `config["features"]["rate_hz"]`)."""
        if views_every_frames is None:
            rate_hz = float(config.get("features", {}).get("rate_hz", 0.0) or 0.0)
            views_every_frames = views_every_for(float(run_info.get("fps", 0.0) or 0.0), rate_hz)
        self.views_every_frames = views_every_frames
        self.out_dir = Path(out_dir)
        self.log_images_every = log_images_every
        self.feature_names = feature_names
        self.tracks = TracksCsv(self.out_dir / "tracks.csv")
        self.pushes = PushesCsv(self.out_dir / "pushes.csv")
        self.timeline = TimelineCsv(self.out_dir / "timeline.csv")
        self.mcap = None
        self.rerun = None
        if write_mcap:
            from pipeline.mcap_log import McapLogger

            self.mcap = McapLogger(self.out_dir / "run.mcap", views_every_frames=views_every_frames)
            with self._writing():
                self.mcap.start()
                run = {**run_info, "views_every_frames": views_every_frames}
                self.mcap.log_config({"pipeline": config, "run": run}, model=model_info)
                self.mcap.log_arena(0, arena)
        if rerun_spawn or rrd_path is not None:
            from pipeline.rerun_sink import RerunSink

            self.rerun = RerunSink(spawn=rerun_spawn, rrd_path=rrd_path, arena=arena)
        self.arena = arena
        self._last_frame = 0  # the latest frame written

    @contextmanager
    def _writing(self) -> Iterator[None]:
        # A failing write (disk full, device gone) is the environment, not a bug: one-line error.
        try:
            yield
        except OSError as exc:
            raise InputError(f"{self.out_dir}: cannot write outputs ({exc.strerror or exc})") from None

    def write_frame(self, vf: VideoFrame, detections: list[Detection]) -> None:
        """The per-frame records that exist before tracking: the image and its detections."""
        jpeg = None
        wants_image = self.log_images_every > 0 and vf.index % self.log_images_every == 0
        if wants_image and (self.mcap is not None or self.rerun is not None):
            ok, buf = cv2.imencode(".jpg", vf.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            jpeg = buf.tobytes() if ok else None
        self.write_detections(vf.index, vf.t_ns, detections, jpeg)

    def write_image(self, frame: int, t_ns: int, jpeg: bytes) -> None:
        """A frame's JPEG on its own (a replay copying the source log's images)."""
        if self.mcap is not None:
            with self._writing():
                self.mcap.log_image(t_ns, jpeg, frame)
        if self.rerun is not None:
            self.rerun.set_time(frame, t_ns)
            self.rerun.log_image(jpeg)

    def write_detections(
        self,
        frame: int,
        t_ns: int,
        detections: list[Detection],
        jpeg: bytes | None = None,
        *,
        encoded: bytes | None = None,
    ) -> None:
        """`encoded`: the detections' /detections message as read from a log, copied rather than re-encoded."""
        if self.mcap is not None:
            with self._writing():
                if jpeg is not None:
                    self.mcap.log_image(t_ns, jpeg, frame)
                self.mcap.log_detections(t_ns, frame, detections, encoded=encoded)
        if self.rerun is not None:
            self.rerun.set_time(frame, t_ns)
            if jpeg is not None:
                self.rerun.log_image(jpeg)
            self.rerun.log_detections(detections, self.arena)

    def write_step(self, step: StepOutput) -> None:
        """Everything the downstream stages produced for one frame (frame -1: end of stream)."""
        with self._writing():
            self._write_step(step)

    def _write_step(self, step: StepOutput) -> None:
        # Observations were taken before this frame's update: they come first, as they are older, and
        # belong to the frame before it (the latest one at or before their time), at their own time.
        for obs, est in _pair(step):
            if self.mcap is not None:
                self.mcap.log_features(obs.t_ns, obs, self.feature_names)
                if est is not None:
                    self.mcap.log_intent(est.t_ns, est)
            if self.rerun is not None and est is not None:
                self.rerun.set_time(self._last_frame, est.t_ns)
                self.rerun.log_intent(est)
        if self.rerun is not None:
            # The end of stream (frame -1) reports pushes that waited out their rest: at the last frame.
            self.rerun.set_time(step.frame if step.frame >= 0 else self._last_frame, step.t_ns)
            if step.frame < 0 and step.finished_pushes:
                self.rerun.log_pushes(step.finished_pushes)
        if step.estimates:
            self.timeline.write(step.estimates)
        if step.frame >= 0:
            self._last_frame = step.frame
            self.tracks.write(step.tracks)
            if self.mcap is not None:
                self.mcap.log_tracks(step.t_ns, step.frame, step.tracks)
                self.mcap.log_active(step.t_ns, step.active)
            if self.rerun is not None:
                self.rerun.log_tracks(step.tracks)
                self.rerun.log_pushes(step.finished_pushes, step.active)
        if step.finished_pushes:
            self.pushes.write(step.finished_pushes)
            if self.mcap is not None:
                self.mcap.log_pushes(step.t_ns, step.finished_pushes)

    def close(self) -> None:
        """Close every output even if one fails, then raise the first failure."""
        closers = [self.tracks.close, self.pushes.close, self.timeline.close]
        closers += [self.mcap.finish] if self.mcap is not None else []
        closers += [self.rerun.close] if self.rerun is not None else []
        first: InputError | None = None
        for close in closers:
            try:
                with self._writing():
                    close()
            except InputError as exc:
                first = first or exc
        if first is not None:
            raise first


def _pair(step: StepOutput):
    estimates = {e.t_ns: e for e in step.estimates}
    for obs in step.observations:
        yield obs, estimates.get(obs.t_ns)
