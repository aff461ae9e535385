"""Training and evaluation sequences from ground-truth scenes.

Ground-truth box trajectories go through the same push detector and feature extractor as
video does (`pipeline.downstream.DownstreamStages.on_tracks`), so a model trained on
position-level trials sees features defined exactly as at run time. Optional position noise
(in arena radii) imitates what perception adds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from models.features import PROGRESS_NAMES, SIMPLE_NAMES, FeatureParams, indicator_names
from models.goal_evidence import EVIDENCE_NAMES
from models.push_gains import GAIN_NAMES
from pipeline.config import PipelineConfig
from pipeline.downstream import DownstreamStages
from pipeline.records import LABELS, NS_PER_S, Track
from recordings.truth import SceneTruth


@dataclass(frozen=True, slots=True)
class Sequence:
    """One trial at the observation rate."""

    X: np.ndarray  # (T, D) features
    y: np.ndarray  # (T,) label index into LABELS
    t_s: np.ndarray  # (T,) observation times
    first_move_index: np.ndarray  # (S,) per goal segment: observation index of its first box motion
    name: str = ""
    observed: np.ndarray | None = None  # (T,) bool: a box was in view (None: at every observation)


def truth_tracks(truth: SceneTruth, *, noise_std_r: float = 0.0, seed: int = 0) -> list[list[Track]]:
    """Per-frame Track lists made from ground truth (ids = box ids), with optional position noise."""
    rng = np.random.default_rng(seed)
    xy = truth.box_xy_m.copy()
    if noise_std_r > 0:
        xy = xy + rng.normal(0.0, noise_std_r * truth.arena_radius_m, size=xy.shape)
    dt = np.gradient(truth.t_s) if truth.n_frames > 1 else np.ones(1)
    v = np.gradient(xy, axis=0) / dt[:, None, None] if truth.n_frames > 1 else np.zeros_like(xy)
    frames = []
    for k in range(truth.n_frames):
        t_ns = int(round(truth.t_s[k] * NS_PER_S))
        frames.append(
            [
                Track(
                    frame=k,
                    t_ns=t_ns,
                    track_id=b.id,
                    color=b.color,
                    xy_m=(float(xy[k, i, 0]), float(xy[k, i, 1])),
                    v_mps=(float(v[k, i, 0]), float(v[k, i, 1])),
                    visible=True,
                    pos_std_m=0.0,
                )
                for i, b in enumerate(truth.boxes)
            ]
        )
    return frames


def labels_at(truth: SceneTruth, t_s: np.ndarray) -> np.ndarray:
    """(T,) label index of the latest truth frame at or before each time."""
    idx = np.clip(np.searchsorted(truth.t_s, t_s + 1e-9, side="right") - 1, 0, truth.n_frames - 1)
    return truth.labels()[idx]


def first_move_indices(truth: SceneTruth, t_s: np.ndarray) -> np.ndarray:
    """Per goal segment, the first observation index at or after its first box motion."""
    return np.array([int(np.searchsorted(t_s, g.t_first_move_s - 1e-9)) for g in truth.goal_segments], dtype=int)


def truth_box_side_m(truth: SceneTruth) -> float | None:
    """The scene's mean box side (what the detector measures as one box), None without boxes."""
    return float(np.mean([b.side_m for b in truth.boxes])) if truth.boxes else None


def sequence_from_truth(
    truth: SceneTruth, config: PipelineConfig, *, noise_std_r: float = 0.0, seed: int = 0, name: str = ""
) -> Sequence:
    stages = DownstreamStages(config, arena_radius_m=truth.arena_radius_m, box_side_m=truth_box_side_m(truth))
    observations = []
    last_t_ns = 0
    for tracks in truth_tracks(truth, noise_std_r=noise_std_r, seed=seed):
        t_ns = tracks[0].t_ns if tracks else last_t_ns
        observations += stages.on_tracks(tracks, frame=tracks[0].frame if tracks else 0, t_ns=t_ns).observations
        last_t_ns = t_ns
    observations += [o for step in stages.finish(last_t_ns=last_t_ns) for o in step.observations]
    t_s = np.array([o.t_ns / NS_PER_S for o in observations])
    X = np.array([o.values for o in observations], dtype=float).reshape(len(observations), -1)
    return Sequence(
        X=X,
        y=labels_at(truth, t_s),
        t_s=t_s,
        first_move_index=first_move_indices(truth, t_s),
        name=name,
    )


def label_names(y: np.ndarray) -> list[str]:
    return [LABELS[int(v)] for v in y]


# --- every feature block once per trial -----------------------------------------------------------

# A set computing every block, so one pass over a trial yields S, I, P, E and G (D is rebuilt per window).
ALL_BLOCKS_SET = "S+D+I+P+E+G"


@dataclass(frozen=True, slots=True)
class TrialFeatures:
    """One trial's S, I, P, E and G blocks at the observation rate, computed once.

    Any (feature set, delta window w) sequence is assembled from these arrays without rerunning
    push detection: the D block is rebuilt from the stored simple-feature series exactly as
    `FeatureExtractor` computes it (now minus the newest value at or before t - w, or minus the
    first value while less than w of history exists).
    """

    simple: np.ndarray  # (T, 5) S block
    indicator: np.ndarray  # (T, K) I block
    progress: np.ndarray  # (T, 19) P block
    evidence: np.ndarray  # (T, len(EVIDENCE_NAMES)) E block
    gains: np.ndarray  # (T, len(GAIN_NAMES)) G block
    t_ns: np.ndarray  # (T,) int64 observation times
    y: np.ndarray  # (T,) label index into LABELS
    first_move_index: np.ndarray  # (S,) per goal segment
    segment_start_index: np.ndarray  # (S,) per goal segment: first observation at or after its start
    params: FeatureParams  # thresholds and sizes the blocks were computed with
    name: str = ""
    observed: np.ndarray | None = None  # (T,) bool: a box was in view (None: at every observation)

    @property
    def n_obs(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        return self.t_ns / NS_PER_S

    def delta(self, delta_w_s: float) -> np.ndarray:
        """(T, 5) D block for window `delta_w_s` seconds (zeros for w = 0)."""
        if delta_w_s <= 0.0:
            return np.zeros_like(self.simple)
        w_ns = int(round(delta_w_s * NS_PER_S))
        back = np.searchsorted(self.t_ns, self.t_ns - w_ns, side="right") - 1
        return self.simple - self.simple[np.maximum(back, 0)]

    def matrix(self, feature_set: str, delta_w_s: float) -> np.ndarray:
        """(T, D) observation matrix of `feature_set` at window `delta_w_s`, columns as `feature_names`."""
        params = self.feature_params(feature_set, delta_w_s)
        parts = {"S": lambda: self.simple, "D": lambda: self.delta(delta_w_s)}
        parts["I"] = lambda: self.indicator
        parts["P"] = lambda: self.progress
        parts["E"] = lambda: self.evidence
        parts["G"] = lambda: self.gains
        blocks = [parts[b]() for b in params.blocks]
        if not blocks:
            return np.zeros((self.n_obs, 0))
        return np.concatenate(blocks, axis=1)

    def feature_params(self, feature_set: str, delta_w_s: float) -> FeatureParams:
        return dataclasses.replace(self.params, feature_set=feature_set, delta_w_s=float(delta_w_s))

    def sequence(self, feature_set: str, delta_w_s: float) -> Sequence:
        return Sequence(
            X=self.matrix(feature_set, delta_w_s),
            y=self.y,
            t_s=self.t_s,
            first_move_index=self.first_move_index,
            name=self.name,
            observed=self.observed,
        )


def segment_start_indices(truth: SceneTruth, t_s: np.ndarray) -> np.ndarray:
    """Per goal segment, the first observation index at or after the segment's start."""
    return np.array([int(np.searchsorted(t_s, g.t_start_s - 1e-9)) for g in truth.goal_segments], dtype=int)


def split_blocks(X: np.ndarray, params: FeatureParams) -> dict[str, np.ndarray]:
    """(T, D) matrix computed with `params` -> its blocks by name, (T, D_b) each."""
    sizes = {
        "S": len(SIMPLE_NAMES),
        "D": len(SIMPLE_NAMES),
        "I": len(indicator_names(params)),
        "P": len(PROGRESS_NAMES),
        "E": len(EVIDENCE_NAMES),
        "G": len(GAIN_NAMES),
    }
    out: dict[str, np.ndarray] = {}
    start = 0
    for b in params.blocks:
        out[b] = X[:, start : start + sizes[b]]
        start += sizes[b]
    if start != X.shape[1]:
        raise ValueError(f"matrix has {X.shape[1]} columns, parameters describe {start}")
    return out


def trial_features_from_sequence(
    seq: Sequence, params: FeatureParams, *, segment_start_index: np.ndarray | None = None
) -> TrialFeatures:
    """Blocks of a sequence computed with a set holding S, I, P, E and G (e.g. `ALL_BLOCKS_SET`)."""
    blocks = split_blocks(seq.X, params)
    missing = [b for b in ("S", "I", "P", "E", "G") if b not in blocks]
    if missing:
        raise ValueError(f"feature set {params.feature_set!r} lacks blocks {missing}")
    if segment_start_index is None:
        change = np.flatnonzero(np.diff(seq.y) != 0) + 1
        segment_start_index = np.concatenate(([0], change)).astype(int)
    return TrialFeatures(
        simple=np.ascontiguousarray(blocks["S"]),
        indicator=np.ascontiguousarray(blocks["I"]),
        progress=np.ascontiguousarray(blocks["P"]),
        evidence=np.ascontiguousarray(blocks["E"]),
        gains=np.ascontiguousarray(blocks["G"]),
        t_ns=np.round(np.asarray(seq.t_s) * NS_PER_S).astype(np.int64),
        y=np.asarray(seq.y, dtype=int),
        first_move_index=np.asarray(seq.first_move_index, dtype=int),
        segment_start_index=np.asarray(segment_start_index, dtype=int),
        params=params,
        name=seq.name,
        observed=seq.observed,
    )


def trial_features_from_truth(
    truth: SceneTruth, config: PipelineConfig, *, noise_std_r: float = 0.0, seed: int = 0, name: str = ""
) -> TrialFeatures:
    """All blocks of one trial with `config`'s thresholds (its feature set and window are ignored)."""
    params = dataclasses.replace(config.features, feature_set=ALL_BLOCKS_SET)
    seq = sequence_from_truth(truth, config.replace(features=params), noise_std_r=noise_std_r, seed=seed, name=name)
    return trial_features_from_sequence(seq, params, segment_start_index=segment_start_indices(truth, seq.t_s))
