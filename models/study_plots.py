"""The study's figures (Section IV) from `run_study`'s results, as PNG files (matplotlib, Agg).

- Fig. 3: CRF accuracy against the delta window w per feature set, full sequence and on-line;
- Fig. 4: decision-tree accuracy against w;
- Fig. 5: TTCC against w for the on-line CRF and the tree, std across folds as error bars, with the
  human reference (Table I) and the earliest-evidence bound;
- Fig. 6: timing diagrams, ground truth against each classifier's label, for a few test trials.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.records import LABELS

MARKERS = ("o", "^", "s", "*", "D", "v", "P", "X", "h", "<")
TIMING_METHODS = ("crf-online", "crf-full", "tree")


def _figure(nrows: int, ncols: int, size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    return plt, fig, axes


def _series(rows: Sequence[dict], feature_set: str, method: str, key: str, std_key: str, windows: Sequence[float]):
    """(w, mean, std) arrays over the windows where this set has a result."""
    by_w = {r["w_s"]: r for r in rows if r["feature_set"] == feature_set and r["method"] == method}
    ws, means, stds = [], [], []
    for w in windows:
        r = by_w.get(w)
        if r is None or r[key] is None:
            continue
        ws.append(w)
        means.append(r[key])
        stds.append(r[std_key] or 0.0)
    return np.array(ws, dtype=float), np.array(means, dtype=float), np.array(stds, dtype=float)


def _sweep_panel(ax, results: dict, method: str, key: str, std_key: str, title: str, ylabel: str) -> None:
    s = results["settings"]
    for i, fs in enumerate(s["feature_sets"]):
        w, m, sd = _series(results["rows"], fs, method, key, std_key, s["windows_s"])
        if w.size:
            line = ax.errorbar(w, m, yerr=sd, marker=MARKERS[i % len(MARKERS)], capsize=3, label=fs, linewidth=1.2)
            if w.size == 1 and len(s["windows_s"]) > 1:
                # A set without deltas is the same at every w: carry its one value across.
                ax.hlines(m[0], min(s["windows_s"]), max(s["windows_s"]), colors=line[0].get_color(), linestyles=":")
    ax.set_title(title)
    ax.set_xlabel("delta window w (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def plot_accuracy(results: dict, path: Path) -> Path:
    """Fig. 3: accuracy vs w per feature set; full sequence (left) and on-line (right)."""
    plt, fig, axes = _figure(1, 2, (12, 4.5))
    _sweep_panel(axes[0, 0], results, "crf-full", "accuracy_mean", "accuracy_std", "CRF, full sequence", "accuracy")
    _sweep_panel(axes[0, 1], results, "crf-online", "accuracy_mean", "accuracy_std", "CRF, on-line", "accuracy")
    for ax in axes[0]:
        ax.set_ylim(0.0, 1.0)
        ax.axhline(results["human_reference"]["accuracy"], color="k", linestyle=":", label="human (study)")
    axes[0, 1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tree_accuracy(results: dict, path: Path) -> Path:
    """Fig. 4: decision-tree accuracy vs w per feature set."""
    plt, fig, axes = _figure(1, 1, (6.5, 4.5))
    ax = axes[0, 0]
    _sweep_panel(ax, results, "tree", "accuracy_mean", "accuracy_std", "Decision tree (per observation)", "accuracy")
    ax.set_ylim(0.0, 1.0)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_ttcc(results: dict, path: Path) -> Path:
    """Fig. 5: TTCC (observations) vs w, on-line CRF (left) and decision tree (right)."""
    plt, fig, axes = _figure(1, 2, (12, 4.5))
    _sweep_panel(axes[0, 0], results, "crf-online", "ttcc_mean_obs", "ttcc_std_obs", "CRF, on-line", "TTCC (obs)")
    _sweep_panel(axes[0, 1], results, "tree", "ttcc_mean_obs", "ttcc_std_obs", "Decision tree", "TTCC (obs)")
    human = results["human_reference"]["ttcc_obs"]
    bound = results["earliest_evidence"]["mean_obs"]
    for ax in axes[0]:
        ax.axhline(human, color="k", linestyle=":", label="human (study)")
        if bound is not None:
            ax.axhline(bound, color="gray", linestyle="--", label="earliest evidence")
        ax.set_ylim(bottom=0.0)
    axes[0, 0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_timing(examples: Sequence[dict], path: Path, *, title: str = "") -> Path:
    """Fig. 6: one row per (test trial, method): ground truth dashed, the method's label solid.

    Each example: {"name", "t_s" (T,), "y_true" (T,), "pred": {method: (T,)}} with label indices.
    """
    rows = [(ex, m) for ex in examples for m in TIMING_METHODS if m in ex["pred"]]
    plt, fig, axes = _figure(max(len(rows), 1), 1, (11, 1.5 * max(len(rows), 1) + 0.6))
    for ax, (ex, method) in zip(axes[:, 0], rows, strict=False):
        t = np.asarray(ex["t_s"], dtype=float)
        ax.step(t, ex["y_true"], where="post", color="tab:blue", linestyle="--", label="ground truth")
        ax.step(t, ex["pred"][method], where="post", color="tab:green", linewidth=1.2, label=method)
        ax.set_yticks(range(len(LABELS)), LABELS, fontsize=7)
        ax.set_ylim(-0.4, len(LABELS) - 0.6)
        ax.set_ylabel(f"{ex['name']}\n{method}", fontsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    if rows:
        axes[0, 0].legend(fontsize=7, loc="upper right", ncols=2)
    if title:
        axes[0, 0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_figures(out_dir: Path, results: dict, *, timing: Sequence[dict] = ()) -> list[str]:
    """Write every figure into `out_dir`; returns the file names written."""
    out_dir = Path(out_dir)
    paths = [
        plot_accuracy(results, out_dir / "fig3_accuracy_vs_w.png"),
        plot_tree_accuracy(results, out_dir / "fig4_tree_accuracy_vs_w.png"),
        plot_ttcc(results, out_dir / "fig5_ttcc_vs_w.png"),
    ]
    if timing:
        best = results.get("best") or {}
        title = f"on-line labels at {best.get('feature_set', '?')}, w = {best.get('w_s', 0):g} s"
        paths.append(plot_timing(timing, out_dir / "fig6_timing.png", title=title))
    return [p.name for p in paths]
