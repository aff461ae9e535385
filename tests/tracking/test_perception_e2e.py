"""End to end on short rendered videos: calibration, detection, tracking and push detection
scored against ground truth (MOTA, IDF1, identity switches, position error, push F1)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from pipeline.config import PipelineConfig
from tracking.evaluation import perceive_scene, score_tracks

HARSH = {"light_gradient": 0.25, "vignette": 0.25, "noise_std": 8.0, "hue_jitter_deg": 10.0, "jpeg_quality": 40}


@dataclass(frozen=True)
class Scene:
    name: str
    seed: int
    size: tuple[int, int]
    fps: float
    counts: tuple[int, int, int]
    radius_m: float
    render: dict = field(default_factory=dict)
    sim: dict = field(default_factory=dict)  # SimParams overrides


SCENES = (
    Scene("default", 5101, (640, 480), 15.0, (2, 3, 2), 1.5),
    Scene("harsh_small", 5102, (480, 360), 10.0, (3, 2, 2), 0.8,
          {**HARSH, "arena_radius_frac_h": 0.4, "arena_center_offset_frac": (0.1, 0.05)}),
    # Boxes outside the detector's side prior (5-9 % of the floor diameter): 3 % and 11 %.
    Scene("small_boxes", 5103, (640, 480), 15.0, (3, 3, 3), 1.5, sim={"box_side_diam": (0.03, 0.035)}),
    Scene("large_boxes", 5104, (640, 480), 15.0, (2, 2, 2), 1.5, sim={"box_side_diam": (0.11, 0.12)}),
)
OFF_PRIOR = ("small_boxes", "large_boxes")


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> dict[str, object]:
    """Each scene rendered once (one goal, ~50 s), perceived and scored."""
    from dataclasses import replace

    from recordings.render import RenderParams, write_video
    from recordings.simulator import SimParams, simulate_scene
    from recordings.truth import save_truth

    out = {}
    for sc in SCENES:
        d: Path = tmp_path_factory.mktemp(f"e2e_{sc.name}")
        truth = simulate_scene(seed=sc.seed, goals=1, rate_hz=sc.fps, boxes_per_color=sc.counts,
                               arena_radius_m=sc.radius_m, params=SimParams(**sc.sim))
        truth.video = write_video(truth, d / "scene.mp4", size=sc.size, fps=sc.fps,
                                  params=replace(RenderParams(), **sc.render), seed=sc.seed, progress=False)
        save_truth(truth, d / "truth.json")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            truth, tracks, pushes = perceive_scene(d, config=PipelineConfig.defaults())
        out[sc.name] = score_tracks(truth, tracks, pushes, scene=sc.name)
        out[sc.name + "/warnings"] = [str(w.message) for w in caught]
    return out


@pytest.mark.parametrize("name", [s.name for s in SCENES])
def test_boxes_of_an_unexpected_size_are_measured_and_said(scored, name):
    said = [m for m in scored[name + "/warnings"] if "of the floor diameter" in m]
    assert len(said) == (1 if name in OFF_PRIOR else 0), said


@pytest.mark.parametrize("name", [s.name for s in SCENES])
def test_boxes_are_tracked_with_stable_identities(scored, name):
    s = scored[name]
    assert s.frames >= 250  # every frame of a ~30-50 s scene comes out of the tracker
    assert s.mota >= 0.98, s
    assert s.idf1 >= 0.97, s
    assert s.id_switches <= 1, s
    assert s.mean_pos_err_r <= 0.02, s


@pytest.mark.parametrize("name", [s.name for s in SCENES])
def test_pushes_are_found_with_their_ends(scored, name):
    s = scored[name]
    assert s.true_pushes >= 4
    assert s.push_f1 >= 0.95, s
