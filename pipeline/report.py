"""Human-facing summaries of a run: the goal-segment table and the timing diagram PNG."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.records import LABELS, NS_PER_S, ArenaCalibration, IntentEstimate
from tracking.white_balance import gains_limited

# The segment table's label for a run of observations with no box in view (their timeline rows
# keep the model's label, a goal, as the file's contract has it).
NO_BOXES_LABEL = "no boxes"


@dataclass(frozen=True, slots=True)
class LabelSegment:
    label: str  # a goal, or NO_BOXES_LABEL
    t_start_s: float
    t_end_s: float
    mean_confidence: float  # NaN for NO_BOXES_LABEL


def _shown_label(e: IntentEstimate) -> str:
    return e.label if e.observed else NO_BOXES_LABEL


def label_segments(estimates: list[IntentEstimate], *, end_ns: int | None = None) -> list[LabelSegment]:
    """Runs of equal on-line labels; a segment ends where the next one starts, the last one where the
    stream ended (`end_ns`, the last frame's time; the last row's time when None or earlier): a label
    holds until the next observation, so a label first given at the last row has a span too.
    Observations made with no box in view form runs of their own, labelled NO_BOXES_LABEL: the
    model's label there says only which goal it would bet on before seeing anything."""
    out: list[LabelSegment] = []
    start = 0
    for i in range(1, len(estimates) + 1):
        if i == len(estimates) or _shown_label(estimates[i]) != _shown_label(estimates[start]):
            label = _shown_label(estimates[start])
            conf = (
                float(np.mean([e.p[LABELS.index(label)] for e in estimates[start:i]]))
                if label in LABELS
                else float("nan")
            )
            if i < len(estimates):
                seg_end_ns = estimates[i].t_ns
            else:
                seg_end_ns = max(estimates[i - 1].t_ns, end_ns if end_ns is not None else 0)
            out.append(LabelSegment(label, estimates[start].t_ns / NS_PER_S, seg_end_ns / NS_PER_S, conf))
            start = i
    return out


def format_scene(
    arena: ArenaCalibration, *, given: bool, box_side_m: float | None, side_given: bool = False,
    balance_gains: tuple[float, float, float] | None = None, max_balance_gain: float | None = None,
) -> str:
    """What the run measured of the scene before its first frame, for the user to check against the
    recording: the arena circle (found, or given with --arena-px), the box side (measured, or given
    as tracking.box_side_m) and, on a second line, a tinted light balanced out on the floor (said to
    be only partly balanced when a gain sits at `max_balance_gain`)."""
    source = "given by --arena-px" if given else "found in the first frames"
    line = (
        f"arena: floor edge centred at ({arena.cx_px:.0f}, {arena.cy_px:.0f}) px, radius {arena.r_px:.0f} px "
        f"= {arena.radius_m:g} m ({arena.m_per_px * 1000:.1f} mm a pixel; {source})"
    )
    if box_side_m is None:
        line += "; box side not measured"
    else:
        source = "; given by tracking.box_side_m" if side_given else ""
        line += f"; box side {box_side_m:.3f} m ({box_side_m / arena.m_per_px:.0f} px{source})"
    if balance_gains is not None:
        b, g, r = balance_gains
        partly = max_balance_gain is not None and gains_limited(balance_gains, max_gain=max_balance_gain)
        line += (
            f"\nlight: the floor is tinted; colours {'partly ' if partly else ''}balanced with gains "
            f"B {b:.2f}, G {g:.2f}, R {r:.2f} (detection.white_balance"
            f"{', limited by detection.max_balance_gain' if partly else ''})"
        )
    return line


def format_box_counts(counts: dict[str, int] | None, pushes: int) -> str:
    """The boxes the tracker followed, per colour, and the pushes found."""
    pushed = f"{pushes} push{'' if pushes == 1 else 'es'}"
    if not counts:
        return f"boxes: none tracked; {pushed}"
    total = sum(counts.values())
    per_color = ", ".join(f"{n} {color}" for color, n in counts.items())
    return f"boxes: {total} tracked ({per_color}); {pushed}"


def format_segments(segments: list[LabelSegment]) -> str:
    lines = [f"{'start_s':>8} {'end_s':>8}  {'label':<10} {'confidence':>10}"]
    lines += [
        f"{s.t_start_s:8.1f} {s.t_end_s:8.1f}  {s.label:<10} "
        + (f"{s.mean_confidence:10.2f}" if s.label in LABELS else f"{'-':>10}")
        for s in segments
    ]
    return "\n".join(lines)


def plot_timeline(
    estimates: list[IntentEstimate],
    path: Path,
    *,
    truth_t_s: np.ndarray | None = None,
    truth_labels: np.ndarray | None = None,
    title: str = "",
) -> None:
    """Timing diagram as in the study: true goal (if known), on-line label, and p(goal) over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([e.t_ns / NS_PER_S for e in estimates])
    p = np.array([e.p for e in estimates]).reshape(-1, len(LABELS))
    label_idx = np.array([LABELS.index(e.label) for e in estimates])
    fig, (ax_label, ax_p) = plt.subplots(2, 1, figsize=(11, 5), sharex=True, height_ratios=(1, 1.3))
    if truth_t_s is not None and truth_labels is not None:
        ax_label.step(truth_t_s, truth_labels, where="post", ls="--", color="tab:blue", lw=2, label="true goal")
    ax_label.step(t, label_idx, where="post", color="tab:green", lw=1.5, label="on-line label")
    ax_label.set_yticks(range(len(LABELS)), LABELS)
    ax_label.set_ylim(-0.5, len(LABELS) - 0.5)
    ax_label.legend(loc="upper right", fontsize=8)
    colors = ("tab:purple", "tab:orange", "tab:cyan")
    for j, name in enumerate(LABELS):
        ax_p.plot(t, p[:, j], color=colors[j], lw=1.2, label=f"p({name})")
    ax_p.set_ylim(-0.02, 1.02)
    ax_p.set_xlabel("video time (s)")
    ax_p.set_ylabel("probability")
    ax_p.legend(loc="upper right", fontsize=8, ncols=3)
    if title:
        ax_label.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
