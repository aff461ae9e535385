"""Everything after detection, wired in order: tracking -> push detection -> features -> on-line CRF.

Three entry points match the three replay starts: `on_detections` (tracker onward),
`on_tracks` (push detection onward) and `on_observation` (decoder only). The object holds no
I/O; the caller hands each `StepOutput` to its sinks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.observation import ObservationClock, established_pushes, make_snapshot
from pipeline.records import LABELS, ActivePush, Detection, IntentEstimate, Observation, PushEvent, Track


@dataclass(slots=True)
class StepOutput:
    """What one frame (or the end of the stream) produced."""

    frame: int
    t_ns: int
    tracks: list[Track] = field(default_factory=list)
    finished_pushes: list[PushEvent] = field(default_factory=list)
    active: list[ActivePush] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    estimates: list[IntentEstimate] = field(default_factory=list)


class DownstreamStages:
    """Stages after detection. `model` may be None to compute features only (training data);
    `m_per_px` is the camera view's scale (None for positions not measured in an image);
    `box_side_m` the boxes' side, which sets the grouping threshold (None: the one in arena radii)."""

    def __init__(self, config: PipelineConfig, *, arena_radius_m: float, model=None,
                 m_per_px: float | None = None, box_side_m: float | None = None) -> None:
        from models.completion_hold import CompletionHold
        from models.features import FeatureExtractor
        from tracking.box_tracker import BoxTracker
        from tracking.push_detection import PushDetector

        self.config = config
        self.arena_radius_m = arena_radius_m
        self.tracker = BoxTracker(config.tracking)
        self.push_detector = PushDetector(config.push.at_scale(m_per_px))
        self.features = FeatureExtractor(config.features.for_box_side(box_side_m, arena_radius_m))
        self.clock = ObservationClock(config.features.rate_hz)
        self.decoder = model.online(config.intent.online_method) if model is not None else None
        self._model_classes = None if model is None else [int(c) for c in model.classes_]
        # A model of other features than these (a test's toy model) has no E block to hold by.
        self.hold = (
            CompletionHold.for_features(self.features.names)
            if model is not None and config.intent.hold_after_completion
            and model.n_features_ == len(self.features.names)
            else None
        )
        self._tracks: list[Track] = []

    # -- entry points ------------------------------------------------------------------------

    def on_detections(self, detections: list[Detection], *, frame: int, t_ns: int) -> list[StepOutput]:
        """One frame's detections in; a StepOutput for every frame the tracker completed.

        While the tracker learns the box counts (its first seconds) frames are held back and
        this returns nothing; then all held frames come out at once, in order. Each frame's
        observations still use only frames up to their own time, so they stay on-line.
        """
        done = self.tracker.update_frames(detections, frame=frame, t_ns=t_ns)
        return [self.on_tracks(tracks, frame=f, t_ns=t) for f, t, tracks in done]

    def on_tracks(self, tracks: list[Track], *, frame: int, t_ns: int) -> StepOutput:
        out = StepOutput(frame=frame, t_ns=t_ns)
        self._observe(self.clock.due_before(t_ns), out)
        self._after_tracks(tracks, out)
        return out

    def on_observation(self, observation: Observation) -> IntentEstimate | None:
        if self.decoder is None:
            return None
        observed = observation.n_boxes != 0
        if not observed:
            # Nothing in view (a recording that starts before the scene): no evidence to weigh.
            p_model = np.asarray(self.decoder.step_unobserved(), dtype=float)
        else:
            p_model = np.asarray(self.decoder.step(observation.values), dtype=float)
        # The model's classes are label indices; order the probabilities as LABELS.
        p = np.zeros(len(LABELS))
        for j, c in enumerate(self._model_classes):
            p[c] = p_model[j]
        # The decoder's own label: the filter's is the argmax of p, the prefix Viterbi's the last label
        # of the best path so far, which p (still the filtered posterior) need not peak at.
        label = int(self.decoder.label)
        if self.hold is not None:
            p, label = self.hold.step(np.asarray(observation.values) if observed else None, p, label)
        return IntentEstimate(
            t_ns=observation.t_ns, label=LABELS[label], p=tuple(float(v) for v in p), observed=observed
        )

    def finish(self, *, last_t_ns: int) -> list[StepOutput]:
        """End of stream: frames still held by the tracker, observations up to the last frame's time,
        then pushes that were still waiting out their rest time (reported after those observations,
        which must not see a decision made with frames later than themselves)."""
        outs = [self.on_tracks(tracks, frame=f, t_ns=t) for f, t, tracks in self.tracker.flush()]
        tail = StepOutput(frame=-1, t_ns=last_t_ns)
        self._observe(self.clock.due_until(last_t_ns), tail)
        tail.finished_pushes = self.push_detector.finish()
        return [*outs, tail]

    # -- internals -----------------------------------------------------------------------------

    def _after_tracks(self, tracks: list[Track], out: StepOutput) -> None:
        self._tracks = tracks
        out.tracks = tracks
        out.finished_pushes = self.push_detector.update(tracks)
        out.active = self.push_detector.active()

    def _observe(self, times_ns: list[int], out: StepOutput) -> None:
        for t_ns in times_ns:
            snapshot = make_snapshot(
                t_ns,
                self._tracks,
                list(self.push_detector.pushes),
                established_pushes(self.push_detector.active(), self.push_detector.params.min_push_dist_m),
                arena_radius_m=self.arena_radius_m,
            )
            observation = self.features.step(snapshot)
            out.observations.append(observation)
            estimate = self.on_observation(observation)
            if estimate is not None:
                out.estimates.append(estimate)
