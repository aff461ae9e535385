"""Perception quality across recording conditions: render a suite of synthetic scenes, run
calibration + detection + tracking + push detection on each video and score it.

    python -m tools.eval_perception CACHE_DIR [--suite default|envelope|random] [--only NAME ...] [--jobs 2]
                                    [--scenes 1] [--draws 16] [--out-csv FILE] [--out-md FILE] [--save-failures]

Scenes are rendered once into `CACHE_DIR/<condition>_<i>/` (truth.json + scene.mp4) and reused
while their description (`condition.json`) is unchanged. Per condition the table gives MOTA,
IDF1, identity switches, the mean position error as a fraction of the arena radius and push
precision / recall / F1 (`tracking.evaluation.score_tracks`), then the mean and the worst row.
Seeds start at 9100 so that no scene repeats one used by the tests.

The `envelope` suite (seeds from 9600, so it shares no scene with the default suite) walks the
edges of the recordings the project must handle, one at a time: beige floor, a wall lighter
than the floor, boxes without outline, strong floor texture, dark and bright exposure with box
saturation and value at their lowest, hues at exactly +-10 degrees of nominal, bare and sleeved
arms, the largest person, 10 fps at 1920x1080 and 30 fps at 320x240, MJPG `.avi` input, the
lighting gradient at +-25 % with a strong vignette, a surround close to the wall's shade (dark
and bright), a thin wall; then two scenes that combine the worst of these, and two tinted lights
(green fluorescent, tungsten) beyond the recordings' white light. The table also gives
the calibration error (centre offset plus radius error of the found floor circle, % of radius).

The `random` suite (seeds from 9900) draws every knob at once, at random inside that envelope,
for each of its 16 conditions (`--draws N` for more; the first 16 are always the same): frame
size and rate, box counts, arena size in metres and in the frame, floor / wall / surround
shades, lighting, noise, compression, box colours, the person's looks and how fast and how
haltingly they push. It checks that no tuning fits only the project's own hand-made conditions.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

SEED_BASE = 9100
ENVELOPE_SEED_BASE = 9600
RANDOM_SEED_BASE = 9900


@dataclass(frozen=True)
class Condition:
    """One recording condition: video geometry, scene content and renderer realism overrides."""

    name: str
    size: tuple[int, int] = (640, 480)
    fps: float = 15.0
    counts: tuple[int, int, int] = (3, 3, 3)
    radius_m: float = 1.5
    goals: int = 2
    render: dict = field(default_factory=dict)  # RenderParams field -> value
    video_suffix: str = ".mp4"  # ".mp4" (mp4v) or ".avi" (MJPG)
    # Every box's hue at exactly +- RenderParams.hue_jitter_deg from nominal (sign per box)
    # instead of uniform within it.
    hue_at_edge: bool = False
    sim: dict = field(default_factory=dict)  # SimParams field -> value: how the person behaves


HARSH = {"light_gradient": 0.25, "vignette": 0.25, "noise_std": 8.0, "hue_jitter_deg": 10.0, "jpeg_quality": 40}


def default_conditions() -> list[Condition]:
    return [
        Condition("default_640x480@15"),
        Condition("small_320x240@10", size=(320, 240), fps=10.0),
        Condition("full_1920x1080@30", size=(1920, 1080), fps=30.0, goals=1),
        Condition("hd_1280x720@24", size=(1280, 720), fps=24.0),
        Condition("counts_2,2,2", counts=(2, 2, 2)),
        Condition("counts_5,5,5", counts=(5, 5, 5)),
        Condition("counts_3,2,5", counts=(3, 2, 5)),
        Condition("radius_0.8m", radius_m=0.8),
        Condition("radius_2.0m", radius_m=2.0),
        Condition("arena_0.3H_offcentre",
                  render={"arena_radius_frac_h": 0.3, "arena_center_offset_frac": (0.25, 0.12)}),
        Condition("arena_0.5H", render={"arena_radius_frac_h": 0.5}),
        Condition("harsh_realism", render=dict(HARSH)),
        # Smallest boxes in pixels (small frame, small arena in the frame, large arena in metres),
        # low rate, most boxes, harsh lighting and compression: every weakness at once.
        Condition(
            "hardest",
            size=(320, 240),
            fps=10.0,
            counts=(5, 4, 5),
            radius_m=2.0,
            render={**HARSH, "arena_radius_frac_h": 0.3, "arena_center_offset_frac": (-0.3, -0.15)},
        ),
    ]


# Envelope colours (b, g, r): a beige floor, a wall lighter than a grey floor, surrounds close
# to a dark and to a light wall's shade.
BEIGE_FLOOR = (168, 196, 214)
LIGHT_WALL = (222, 226, 230)
# Tinted lights as (b, g, r) gains on the image.
GREEN_LIGHT = (0.9, 1.15, 0.9)
TUNGSTEN_LIGHT = (0.72, 0.93, 1.25)
EDGE = {"light_gradient": 0.25, "vignette": 0.3, "noise_std": 6.0, "jpeg_quality": 50}


def envelope_conditions() -> list[Condition]:
    """One envelope edge per condition, then two combined worst cases (see the module notes)."""
    dark = {"floor_bgr": (112, 116, 120), "wall_bgr": (52, 54, 56), "outside_bgr": (24, 25, 26),
            "val_range": (0.4, 0.45), "sat_range": (0.5, 0.55)}
    bright = {"floor_bgr": (214, 220, 226), "wall_bgr": (130, 134, 138), "outside_bgr": (70, 72, 74),
              "val_range": (0.95, 1.0), "sat_range": (0.5, 0.55)}
    return [
        Condition("beige_floor", render={"floor_bgr": BEIGE_FLOOR, "wall_bgr": (100, 118, 130)}),
        Condition("wall_lighter", render={"wall_bgr": LIGHT_WALL, "outside_bgr": (60, 60, 60)}),
        Condition("no_outline", render={"outline_px": 0}),
        Condition("strong_texture", render={"floor_texture_std": 10.0}),
        Condition("dark_exposure", render=dark),
        Condition("bright_exposure", render=bright),
        Condition("hue_edge", counts=(4, 4, 4), hue_at_edge=True, render={"hue_jitter_deg": 10.0}),
        Condition("arms_skin", render={"arms": "skin"}),
        Condition("arms_sleeve", render={"arms": "sleeve"}),
        Condition("big_person", render={"person_scale": 0.5, "person_depth_ratio": 0.8}),
        Condition("full_1920x1080@10", size=(1920, 1080), fps=10.0),
        Condition("small_320x240@30", size=(320, 240), fps=30.0),
        Condition("avi_mjpg", video_suffix=".avi"),
        Condition("light_edge", render={"light_gradient": 0.25, "vignette": 0.3}),
        Condition("outside_dark_near_wall", render={"wall_bgr": (70, 72, 74), "outside_bgr": (58, 60, 62)}),
        Condition("outside_bright_near_wall", render={"wall_bgr": LIGHT_WALL, "outside_bgr": (236, 238, 240)}),
        Condition("thin_wall", render={"wall_thickness_frac_r": 0.015}),
        # Small boxes in pixels, uneven counts, off-centre, every appearance edge at once.
        Condition(
            "worst_small",
            size=(320, 240),
            fps=30.0,
            counts=(5, 2, 4),
            radius_m=2.0,
            hue_at_edge=True,
            render={**EDGE, "arena_radius_frac_h": 0.32, "arena_center_offset_frac": (0.3, -0.1),
                    "floor_bgr": BEIGE_FLOOR, "wall_bgr": LIGHT_WALL, "outside_bgr": (236, 238, 240),
                    "outline_px": 0, "floor_texture_std": 8.0, "hue_jitter_deg": 10.0,
                    "val_range": (0.4, 0.5), "sat_range": (0.5, 0.6), "person_scale": 0.45, "arms": "sleeve"},
        ),
        # Large frames at a low rate through MJPG, dark exposure, a dark surround near the wall.
        Condition(
            "worst_large",
            size=(1920, 1080),
            fps=10.0,
            counts=(2, 5, 3),
            radius_m=0.8,
            video_suffix=".avi",
            hue_at_edge=True,
            render={**EDGE, "arena_radius_frac_h": 0.48, "arena_center_offset_frac": (-0.2, 0.0),
                    **dark, "wall_bgr": (70, 72, 74), "outside_bgr": (60, 62, 64), "floor_texture_std": 8.0,
                    "hue_jitter_deg": 10.0, "person_scale": 0.5, "arms": "skin"},
        ),
        # Beyond the recordings' white light: a green fluorescent cast and a tungsten lamp.
        Condition("green_light", render={"light_bgr": GREEN_LIGHT}),
        Condition("tungsten_light", render={"light_bgr": TUNGSTEN_LIGHT}),
    ]


# Frame sizes and rates a user's camera may give, for the random suite.
RANDOM_SIZES = ((320, 240), (426, 240), (640, 360), (640, 480), (800, 600), (960, 540), (1024, 768),
                (1280, 720), (1600, 900), (1920, 1080))
RANDOM_FPS = (10.0, 12.0, 15.0, 20.0, 24.0, 25.0, 30.0)
RANDOM_CONDITIONS = 16


def random_conditions(n: int = RANDOM_CONDITIONS) -> list[Condition]:
    """`n` recordings drawn at random inside the envelope the project must handle, every knob at
    once: frame size and rate, box counts, arena size in metres and in the frame, floor, wall and
    surround shades, lighting, noise, compression, box colours, the person's looks and how they
    push. Condition i is drawn from its own seed, so the list is the same on every machine and a
    longer list begins with a shorter one."""
    return [_random_condition(i, np.random.default_rng((RANDOM_SEED_BASE, i))) for i in range(n)]


def _random_condition(i: int, rng: np.random.Generator) -> Condition:
    size = RANDOM_SIZES[int(rng.integers(len(RANDOM_SIZES)))]
    radius_frac_h = float(rng.uniform(0.3, 0.5))
    # The floor stays in view (with room for a wall ring of up to 12 % of the radius, where the
    # frame leaves it; an arena filling the frame height shows its floor edge only).
    room_y = max(0.0, 0.5 - 1.12 * radius_frac_h)
    room_x = max(0.0, min(0.5, size[0] / size[1] / 2.0 - 1.12 * radius_frac_h))
    floor = _random_floor(rng)
    floor_mean = sum(floor) / 3.0
    if floor_mean > 150.0 and rng.random() < 0.3:
        wall = _grey(min(250.0, floor_mean + rng.uniform(30.0, 60.0)), rng)  # a wall lighter than the floor
    else:
        wall = _grey(floor_mean * rng.uniform(0.3, 0.7), rng)
    while True:
        outside = _grey(rng.uniform(15.0, 245.0), rng)
        if abs(sum(outside) - sum(wall)) / 3.0 >= 15.0 and abs(sum(outside) - sum(floor)) / 3.0 >= 25.0:
            break
    sat_lo, val_lo = float(rng.uniform(0.5, 0.8)), float(rng.uniform(0.4, 0.75))
    render = {
        "arena_radius_frac_h": round(radius_frac_h, 3),
        "arena_center_offset_frac": (round(float(rng.uniform(-room_x, room_x)), 3),
                                     round(float(rng.uniform(-room_y, room_y)), 3)),
        "floor_bgr": floor, "wall_bgr": wall, "outside_bgr": outside,
        "floor_texture_std": round(float(rng.uniform(0.0, 10.0)), 1),
        "light_gradient": round(float(rng.uniform(0.0, 0.25)), 3),
        "vignette": round(float(rng.uniform(0.0, 0.3)), 3),
        "noise_std": round(float(rng.uniform(0.0, 8.0)), 1),
        "jpeg_quality": None if rng.random() < 0.3 else int(rng.integers(40, 91)),
        "hue_jitter_deg": round(float(rng.uniform(0.0, 10.0)), 1),
        "sat_range": (round(sat_lo, 2), round(min(1.0, sat_lo + float(rng.uniform(0.1, 0.3))), 2)),
        "val_range": (round(val_lo, 2), round(min(1.0, val_lo + float(rng.uniform(0.1, 0.3))), 2)),
        "outline_px": int(rng.integers(0, 3)),
        "person_scale": round(float(rng.uniform(0.28, 0.5)), 3),
        "person_depth_ratio": round(float(rng.uniform(0.6, 0.9)), 2),
        "arms": ("skin", "sleeve")[int(rng.integers(2))],
    }
    push_lo = float(rng.uniform(0.1, 0.35))
    sim = {
        "push_speed_mps": (round(push_lo, 2), round(push_lo + float(rng.uniform(0.05, 0.3)), 2)),
        "walk_speed_mps": (round(float(rng.uniform(0.4, 0.8)), 2), round(float(rng.uniform(0.9, 1.5)), 2)),
        "pause_prob": round(float(rng.uniform(0.0, 0.5)), 2),
        "pause_s": (0.3, round(float(rng.uniform(0.8, 2.0)), 2)),
        "between_boxes_pause_s": (round(float(rng.uniform(0.0, 0.5)), 2), round(float(rng.uniform(0.8, 2.0)), 2)),
    }
    counts = tuple(int(v) for v in rng.integers(2, 6, size=3))
    return Condition(
        f"random_{i:02d}",
        size=size,
        fps=RANDOM_FPS[int(rng.integers(len(RANDOM_FPS)))],
        counts=counts,
        radius_m=round(float(rng.uniform(0.8, 2.0)), 2),
        render=render,
        video_suffix=".avi" if rng.random() < 0.2 else ".mp4",
        sim=sim,
    )


def _random_floor(rng: np.random.Generator) -> tuple[int, int, int]:
    """A grey or beige floor (unsaturated), mid to light."""
    import colorsys

    value = float(rng.uniform(0.45, 0.85))
    if rng.random() < 0.5:
        r, g, b = colorsys.hsv_to_rgb(float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.0, 0.04)), value)
    else:
        r, g, b = colorsys.hsv_to_rgb(float(rng.uniform(25.0, 45.0)) / 360.0, float(rng.uniform(0.08, 0.25)), value)
    return (round(255 * b), round(255 * g), round(255 * r))


def _grey(level: float, rng: np.random.Generator) -> tuple[int, int, int]:
    """A near-grey (b, g, r) of mean `level`, each channel off by up to 3 levels."""
    return tuple(int(np.clip(round(level + float(rng.uniform(-3.0, 3.0))), 0, 255)) for _ in range(3))


SUITES = {
    "default": (default_conditions, SEED_BASE),
    "envelope": (envelope_conditions, ENVELOPE_SEED_BASE),
    "random": (random_conditions, RANDOM_SEED_BASE),
}


def _render_params(cond: Condition):
    from recordings.render import RenderParams

    return replace(RenderParams(), **cond.render)


def _sim_params(cond: Condition):
    from recordings.simulator import SimParams

    return replace(SimParams(), **cond.sim)


def _describe(cond: Condition, seed: int) -> dict:
    d = asdict(cond)
    # Fields at their defaults are left out, so adding one does not invalidate cached scenes.
    for name, default in (("video_suffix", ".mp4"), ("hue_at_edge", False), ("sim", {})):
        if d[name] == default:
            del d[name]
    d["seed"] = seed
    return json.loads(json.dumps(d))


def _edge_hue_renderer(truth, *, size: tuple[int, int], params, seed: int):
    """A `SceneRenderer` whose boxes sit at exactly +- `params.hue_jitter_deg` from their nominal
    hue (the sign drawn per box from `seed`), saturation and value drawn as usual."""
    from recordings.render import BOX_HUE_DEG, SceneRenderer, _hsv_to_bgr, _scaled

    class EdgeHueRenderer(SceneRenderer):
        def _make_box_colours(self, rng):
            fills = []
            for box in self.truth.boxes:
                sign = 1.0 if rng.random() < 0.5 else -1.0
                hue = BOX_HUE_DEG[box.color] + sign * self.params.hue_jitter_deg
                fills.append(_hsv_to_bgr(hue, rng.uniform(*self.params.sat_range), rng.uniform(*self.params.val_range)))
            return tuple(fills), tuple(_scaled(c, 0.35) for c in fills)

    return EdgeHueRenderer(truth, size=size, params=params, seed=seed)


def _write_scene_video(truth, path: Path, cond: Condition, seed: int):
    """Render `truth` into `path` as `cond` says -> the `VideoInfo` to store in the truth."""
    import cv2

    from recordings.render import VIDEO_CODECS, write_video
    from recordings.truth import VideoInfo

    params = _render_params(cond)
    if not cond.hue_at_edge:
        return write_video(truth, path, size=cond.size, fps=cond.fps, params=params, seed=seed, progress=False)
    renderer = _edge_hue_renderer(truth, size=cond.size, params=params, seed=seed)
    codec = VIDEO_CODECS[path.suffix.lower()]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), float(cond.fps), cond.size)
    try:
        for k in range(truth.n_frames):
            writer.write(renderer.render(k))
    finally:
        writer.release()
    return VideoInfo(file=path.name, width=cond.size[0], height=cond.size[1], fps=float(cond.fps),
                     arena_px=renderer.arena_px)


def ensure_scene(scene_dir: Path, cond: Condition, seed: int) -> Path:
    """Render `cond` with `seed` into `scene_dir` unless an identical scene is already there."""
    from recordings.simulator import simulate_scene
    from recordings.truth import save_truth

    scene_dir = Path(scene_dir)
    desc_path = scene_dir / "condition.json"
    desc = _describe(cond, seed)
    video = scene_dir / f"scene{cond.video_suffix}"
    if desc_path.is_file() and (scene_dir / "truth.json").is_file() and video.is_file():
        if json.loads(desc_path.read_text()) == desc:
            return scene_dir
    scene_dir.mkdir(parents=True, exist_ok=True)
    for old in scene_dir.glob("scene.*"):
        old.unlink()
    truth = simulate_scene(seed=seed, goals=cond.goals, rate_hz=cond.fps, boxes_per_color=cond.counts,
                           arena_radius_m=cond.radius_m, params=_sim_params(cond))
    truth.video = _write_scene_video(truth, video, cond, seed)
    save_truth(truth, scene_dir / "truth.json")
    desc_path.write_text(json.dumps(desc, indent=1) + "\n")
    return scene_dir


@dataclass(frozen=True)
class Row:
    condition: str
    scene: str
    frames: int
    mota: float
    idf1: float
    id_switches: int
    err_r: float
    cal_err_r: float  # |found centre - true centre| + |found radius - true radius|, / true radius
    push_p: float
    push_r: float
    push_f1: float
    true_pushes: int  # scored: at least tracking.evaluation.MIN_SCORED_PUSH_M long
    detected_pushes: int
    short_true_pushes: int  # shorter true pushes, not scored (jitter by the push detector's definition)
    seconds: float


def _run_one(args: tuple[Condition, int, str, bool]) -> Row:
    cond, seed, scene_dir, save_failures = args
    from pipeline.config import PipelineConfig
    from tracking.evaluation import perceive_scene, score_tracks

    start = time.perf_counter()
    ensure_scene(Path(scene_dir), cond, seed)
    config = PipelineConfig.defaults()
    truth, tracks, pushes = perceive_scene(Path(scene_dir), config=config)
    s = score_tracks(truth, tracks, pushes, scene=scene_dir)
    if save_failures:
        write_diagnostics(Path(scene_dir), truth, tracks, pushes)
    return Row(cond.name, Path(scene_dir).name, s.frames, s.mota, s.idf1, s.id_switches, s.mean_pos_err_r,
               _calibration_error_r(Path(scene_dir), truth, config), s.push_precision, s.push_recall, s.push_f1,
               s.true_pushes, s.detected_pushes, s.short_true_pushes, time.perf_counter() - start)


def _calibration_error_r(scene_dir: Path, truth, config) -> float:
    """Calibration error of the scene's video as the pipeline finds it, in true floor radii."""
    from pipeline.process import calibrate
    from pipeline.video import probe_video
    from tracking.evaluation import scene_video

    info = probe_video(scene_video(scene_dir, truth))
    arena = calibrate(info, arena_px=None, arena_radius_m=truth.arena_radius_m, config=config)
    cx, cy, r = truth.video.arena_px
    return (float(np.hypot(arena.cx_px - cx, arena.cy_px - cy)) + abs(arena.r_px - r)) / r


def write_diagnostics(scene_dir: Path, truth, tracks, pushes) -> None:
    """`diagnostics.json`: unmatched true pushes, unmatched detected pushes and id switches (frames)."""
    from tracking.evaluation import PUSH_MATCH_S, track_to_box_map

    side_m = float(np.mean([b.side_m for b in truth.boxes]))
    t2b = track_to_box_map(truth, tracks)
    det = [
        {"track": p.track_id, "box": t2b.get(p.track_id), "t0": p.t_start_ns / 1e9, "t1": p.t_end_ns / 1e9,
         "end": [round(v, 3) for v in p.end_xy_m]}
        for p in pushes
    ]
    true = [{"box": q.box_id, "t0": q.t_start_s, "t1": q.t_end_s, "end": [round(v, 3) for v in q.end_xy_m]}
            for q in truth.pushes]

    def near(a: dict, b: dict) -> bool:
        return (a["box"] == b["box"] and abs(a["t1"] - b["t1"]) <= PUSH_MATCH_S
                and float(np.hypot(a["end"][0] - b["end"][0], a["end"][1] - b["end"][1])) <= side_m)

    # Which box each track sits on, frame by frame: a change marks an id switch or a swap.
    owner_changes = []
    last: dict[int, int] = {}
    for k, frame_tracks in enumerate(tracks[: truth.n_frames]):
        for t in frame_tracks:
            d = np.linalg.norm(truth.box_xy_m[k] - np.asarray(t.xy_m), axis=1)
            j = int(np.argmin(d))
            if d[j] > side_m:
                continue
            box = truth.boxes[j].id
            if t.track_id in last and last[t.track_id] != box:
                owner_changes.append({"frame": k, "t": round(float(truth.t_s[k]), 2), "track": t.track_id,
                                      "from": last[t.track_id], "to": box})
            last[t.track_id] = box
    doc = {
        "missed_true": [q for q in true if not any(near(p, q) for p in det)],
        "spurious_detected": [p for p in det if not any(near(p, q) for q in true)],
        "owner_changes": owner_changes,
    }
    (scene_dir / "diagnostics.json").write_text(json.dumps(doc, indent=1) + "\n")


HEADER = ("condition", "MOTA", "IDF1", "IDsw", "err %r", "cal %r", "push P", "push R", "push F1", "pushes t/d")


def _cells(name: str, mota: float, idf1: float, idsw: float, err: float, cal: float, p: float, r: float,
           f1: float, pushes: str) -> tuple[str, ...]:
    idsw_s = f"{idsw:.0f}" if float(idsw).is_integer() else f"{idsw:.2f}"
    return (name, f"{mota:.3f}", f"{idf1:.3f}", idsw_s, f"{100 * err:.2f}", f"{100 * cal:.2f}", f"{p:.3f}",
            f"{r:.3f}", f"{f1:.3f}", pushes)


def _push_counts(r: Row) -> str:
    short = f" +{r.short_true_pushes} short" if r.short_true_pushes else ""
    return f"{r.true_pushes}/{r.detected_pushes}{short}"


def summary_rows(rows: list[Row]) -> list[tuple[str, ...]]:
    """Per-scene cells, then the mean and the worst value of each column."""
    out = [_cells(f"{r.condition}/{r.scene.rsplit('_', 1)[-1]}", r.mota, r.idf1, r.id_switches, r.err_r,
                  r.cal_err_r, r.push_p, r.push_r, r.push_f1, _push_counts(r)) for r in rows]
    if rows:
        col = {k: np.array([getattr(r, k) for r in rows], dtype=float)
               for k in ("mota", "idf1", "id_switches", "err_r", "cal_err_r", "push_p", "push_r", "push_f1")}
        out.append(_cells("mean", *(float(col[k].mean()) for k in col), ""))
        out.append(_cells("worst", col["mota"].min(), col["idf1"].min(), col["id_switches"].max(),
                          col["err_r"].max(), col["cal_err_r"].max(), col["push_p"].min(), col["push_r"].min(),
                          col["push_f1"].min(), ""))
    return out


def format_table(rows: list[Row]) -> str:
    cells = [HEADER, *summary_rows(rows)]
    widths = [max(len(c[i]) for c in cells) for i in range(len(HEADER))]
    return "\n".join("  ".join(c[i].ljust(widths[i]) if i == 0 else c[i].rjust(widths[i])
                               for i in range(len(HEADER))) for c in cells)


def format_markdown(rows: list[Row]) -> str:
    cells = summary_rows(rows)
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(c) + " |" for c in cells]
    return "\n".join(lines) + "\n"


def run_suite(cache_dir: Path, *, conditions: list[Condition], scenes: int = 1, jobs: int = 2,
              save_failures: bool = False, seed_base: int = SEED_BASE,
              positions: list[int] | None = None) -> list[Row]:
    """Render (if needed) and score every condition's scenes; rows in condition order.

    Scene i of a condition at `positions[c]` in its suite (default: its index in `conditions`)
    has seed `seed_base + 10 positions[c] + i`, so a subset run sees the same scenes as a full one."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    if positions is None:
        positions = list(range(len(conditions)))
    work = []
    for ci, cond in zip(positions, conditions, strict=True):
        for i in range(scenes):
            seed = seed_base + 10 * ci + i
            work.append((cond, seed, str(cache_dir / f"{cond.name}_{i}"), save_failures))
    # Largest videos first so the pool is not left waiting on one at the end.
    order = sorted(range(len(work)), key=lambda j: -work[j][0].size[0] * work[j][0].size[1] * work[j][0].fps)
    results: dict[int, Row] = {}
    if jobs <= 1:
        for j in order:
            results[j] = _run_one(work[j])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for j, row in zip(order, pool.map(_run_one, [work[j] for j in order]), strict=True):
                results[j] = row
    return [results[j] for j in range(len(work))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cache_dir", type=Path, help="folder for the rendered scenes (reused between runs)")
    ap.add_argument("--suite", choices=sorted(SUITES), default="default",
                    help="condition list: the project's usual conditions, the recording envelope's edges, "
                         "or random draws inside it")
    ap.add_argument("--only", nargs="*", default=None, help="condition names to run (default: all)")
    ap.add_argument("--scenes", type=int, default=1, help="scenes (seeds) per condition")
    ap.add_argument("--draws", type=int, default=RANDOM_CONDITIONS,
                    help=f"random suite: conditions drawn (default {RANDOM_CONDITIONS}; more extend the same list)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out-csv", type=Path, default=None, help="default CACHE_DIR/perception.csv")
    ap.add_argument("--out-md", type=Path, default=None, help="default CACHE_DIR/perception.md")
    ap.add_argument("--save-failures", action="store_true",
                    help="write diagnostics.json (missed / spurious pushes, id changes) in each scene folder")
    args = ap.parse_args(argv)
    make_conditions, seed_base = SUITES[args.suite]
    if args.draws < 1:
        print(f"eval_perception: --draws must be >= 1, got {args.draws}", file=sys.stderr)
        return 2
    conditions = random_conditions(args.draws) if args.suite == "random" else make_conditions()
    if args.only:
        known = {c.name for c in conditions}
        unknown = sorted(set(args.only) - known)
        if unknown:
            print(f"eval_perception: unknown condition(s) {unknown}; known: {sorted(known)}", file=sys.stderr)
            return 2
    positions = [i for i, c in enumerate(conditions) if not args.only or c.name in args.only]
    conditions = [conditions[i] for i in positions]
    start = time.perf_counter()
    rows = run_suite(args.cache_dir, conditions=conditions, scenes=args.scenes, jobs=args.jobs,
                     save_failures=args.save_failures, seed_base=seed_base, positions=positions)
    wall_s = time.perf_counter() - start
    # The files first: a printout that fails (a reader that has gone: `| head`) leaves them written.
    out_csv = args.out_csv or args.cache_dir / "perception.csv"
    out_md = args.out_md or args.cache_dir / "perception.md"
    with out_csv.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0]).keys()))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    out_md.write_text(format_markdown(rows))
    print(format_table(rows))
    print(f"{len(rows)} scenes, {sum(r.frames for r in rows)} frames, {wall_s:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
