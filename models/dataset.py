"""Training and evaluation sequences from ground-truth scenes.

Ground-truth box trajectories go through the same push detector and feature extractor as
video does (`pipeline.downstream.DownstreamStages.on_tracks`), so a model trained on
position-level trials sees features defined exactly as at run time. Optional position noise
(in arena radii) imitates what perception adds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def sequence_from_truth(
    truth: SceneTruth, config: PipelineConfig, *, noise_std_r: float = 0.0, seed: int = 0, name: str = ""
) -> Sequence:
    stages = DownstreamStages(config, arena_radius_m=truth.arena_radius_m)
    observations = []
    last_t_ns = 0
    for tracks in truth_tracks(truth, noise_std_r=noise_std_r, seed=seed):
        t_ns = tracks[0].t_ns if tracks else last_t_ns
        observations += stages.on_tracks(tracks, frame=tracks[0].frame if tracks else 0, t_ns=t_ns).observations
        last_t_ns = t_ns
    observations += stages.finish(last_t_ns=last_t_ns).observations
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
