"""The study's experiments (Section IV): leave-one-out cross-validation over trials.

For every held-out trial (fold), every feature set and every delta window w, three classifiers are
trained on the other trials and scored on the held-out one:

- `crf-online`: the CRF's forward filter, label_t = argmax p(y_t | x_1..t) (the study's on-line method);
- `crf-prefix-viterbi`: the last label of the Viterbi path over x_1..t (reported for the best setting);
- `crf-full`: Viterbi over the whole sequence (the study's full-observation method);
- `crf-piecewise-online`: the forward filter of the same CRF trained piecewise (`models.crf`), as
  `boxintent train` trains the shipped model;
- `crf-piecewise-held`: its labels held from a goal's completion until a push starts after it
  (`models.completion_hold`), as `process` reports them by default;
- `tree`: a decision tree on single observations (always on-line, Fig. 4).

Metrics per fold: accuracy, the study's Time To Correct Classification per goal segment (observations
from the goal change until the label becomes correct and stays correct to the segment's end), the
number of segments never steadily correct, and the earliest-evidence bound (observations from the
goal change to the goal's first box motion: no observer can be right sooner except by luck).

All feature blocks are computed once per trial (`models.dataset.TrialFeatures`); every (set, w)
matrix is assembled from them. Folds x feature sets run in a process pool.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models import metrics
from models.completion_hold import CompletionHold
from models.dataset import TrialFeatures, trial_features_from_sequence, trial_features_from_truth
from models.features import FEATURE_SETS, FeatureParams, feature_names
from models.training import EVIDENCE_SCALE, PIECEWISE_L2, recipe_crf
from pipeline.config import PipelineConfig
from pipeline.errors import ConfigError, InputError
from pipeline.outputs import prepare_out_dir
from pipeline.parallel import check_jobs, ordered_map
from pipeline.records import NS_PER_S

DEFAULT_WINDOWS_S: tuple[float, ...] = (0, 0.5, 1, 2, 3, 4, 6, 8, 11, 15)
# What a study writes: a folder holding any of these is another study's report.
STUDY_FILES = (
    "report.md",
    "results.json",
    "fig3_accuracy_vs_w.png",
    "fig4_tree_accuracy_vs_w.png",
    "fig5_ttcc_vs_w.png",
    "fig6_timing.png",
)
STUDY_FEATURE_SETS: tuple[str, ...] = ("S", "D", "S+D", "S+D+I", "D+I")
OUR_FEATURE_SETS: tuple[str, ...] = ("S+E", "S+D+E", "S+D+I+P+E", "S+D+E+G")
DEFAULT_FEATURE_SETS: tuple[str, ...] = STUDY_FEATURE_SETS + OUR_FEATURE_SETS

METHODS: tuple[str, ...] = (
    "crf-online", "crf-prefix-viterbi", "crf-full", "crf-piecewise-online", "crf-piecewise-held", "tree"
)

# Table I of the study: the best human observers (subjects B and E).
HUMAN_REFERENCE = {"accuracy": 0.76, "accuracy_std": 0.043, "ttcc_obs": 9.5, "ttcc_std_obs": 4.79}

DEFAULT_L2 = 1.0
DEFAULT_MAX_ITER = 200
# L-BFGS relative-decrease stop for the sweep's many fits: the optimum's log-likelihood moves by
# well under 1% past this, at about half the iterations of the CRF's default 1e-6.
DEFAULT_TOL = 1e-4
TIMING_DIAGRAMS = 3


# --- per-sequence scores --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SequenceScore:
    """Scores of one labelling of one test sequence (`models.metrics` definitions)."""

    accuracy: float
    ttcc_obs: tuple[int, ...]  # per goal segment; a never-correct segment counts its full length
    never_correct: tuple[bool, ...]  # per goal segment: the label is wrong at its last observation

    @property
    def segments(self) -> int:
        return len(self.ttcc_obs)

    @property
    def n_never_correct(self) -> int:
        return sum(self.never_correct)

    @property
    def ttcc_correct_obs(self) -> tuple[int, ...]:
        """TTCC of the segments that did become steadily correct."""
        return tuple(t for t, n in zip(self.ttcc_obs, self.never_correct, strict=True) if not n)


def _nonempty_segments(start_index: np.ndarray, n_obs: int) -> list[tuple[int, int, int]]:
    """(S,) goal segment start observation indices -> (k, start, end) of each non-empty segment k."""
    starts = np.clip(np.asarray(start_index, dtype=int), 0, n_obs)
    ends = np.append(starts[1:], n_obs)
    return [(k, int(a), int(b)) for k, (a, b) in enumerate(zip(starts, ends, strict=True)) if b > a]


def segment_bounds(start_index: np.ndarray, n_obs: int) -> list[tuple[int, int]]:
    """(S,) goal segment start observation indices -> [start, end) of each non-empty segment."""
    return [(a, b) for _, a, b in _nonempty_segments(start_index, n_obs)]


def score_sequence(y_true: np.ndarray, y_pred: np.ndarray, start_index: np.ndarray) -> SequenceScore:
    """Accuracy and per-goal-segment TTCC of `y_pred` (T,) against `y_true` (T,)."""
    y_true = np.asarray(y_true)
    y_pred = np.asarray(y_pred)
    per_segment = metrics.ttcc(y_true, y_pred, segment_bounds=segment_bounds(start_index, y_true.shape[0]))
    return SequenceScore(
        accuracy=metrics.accuracy(y_true, y_pred),
        ttcc_obs=tuple(s.ttcc_obs for s in per_segment),
        never_correct=tuple(s.never_correct for s in per_segment),
    )


def earliest_evidence_obs(trial: TrialFeatures) -> list[int]:
    """Per goal segment: observations from the goal change to its first box motion (a TTCC lower bound)."""
    segs = _nonempty_segments(trial.segment_start_index, trial.n_obs)
    first = [int(trial.first_move_index[k]) if k < len(trial.first_move_index) else None for k, _, _ in segs]
    return metrics.earliest_evidence(trial.y, first, segment_bounds=[(a, b) for _, a, b in segs])


# --- one fold ----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FoldTask:
    """Train on every trial but `test`, score on `test`, for one feature set over several windows."""

    test: int
    feature_set: str
    windows_s: tuple[float, ...]
    l2: float
    max_iter: int
    tol: float = DEFAULT_TOL
    tree_params: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CellResult:
    """One (fold, feature set, w, method) outcome, with the predicted labels for timing diagrams."""

    test: int
    feature_set: str
    w_s: float
    method: str
    score: SequenceScore
    y_pred: np.ndarray  # (T,) int8


def applicable(feature_set: str, w_s: float) -> bool:
    """False when the set has no features at this window (e.g. "D" at w = 0, which disables deltas)."""
    blocks = [b for b in FEATURE_SETS[feature_set] if b != "D" or w_s > 0]
    return bool(blocks)


def windows_for(feature_set: str, windows_s: Sequence[float]) -> tuple[float, ...]:
    """The windows worth running for a set: all of them with a D block, else only the smallest
    (without D the features, hence every result, are the same at every w)."""
    windows = tuple(float(w) for w in windows_s)
    if "D" not in FEATURE_SETS[feature_set]:
        return (min(windows),) if windows else ()
    return tuple(w for w in windows if applicable(feature_set, w))


def train_indices(n_trials: int, test: int) -> list[int]:
    """Training trials of fold `test`: every trial except the held-out one."""
    return [i for i in range(n_trials) if i != test]


def online_labels(model, X: np.ndarray, observed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T,D) -> ((T,) filter labels argmax p(y_t|x_1..t), (T,) prefix-Viterbi labels), in class values.
    `observed` (T,) bool: False where no box was in view, a step the decoder does not weigh, as in
    `process` (None: every row is weighed)."""
    decoder = model.online("prefix-viterbi")
    classes = np.asarray(model.classes_)
    filt = np.empty(X.shape[0], dtype=classes.dtype)
    prefix = np.empty(X.shape[0], dtype=classes.dtype)
    for t in range(X.shape[0]):
        p = decoder.step(X[t]) if observed is None or observed[t] else decoder.step_unobserved()
        filt[t] = classes[int(np.argmax(p))]
        prefix[t] = decoder.label
    return filt, prefix


def run_fold(task: FoldTask, trials: Sequence[TrialFeatures]) -> list[CellResult]:
    """Every window of one (fold, feature set): CRF (on-line, prefix Viterbi, full), the CRF trained
    piecewise (on-line) and decision tree."""
    from models.baselines import DecisionTreeBaseline
    from models.crf import LinearChainCRF

    train = [trials[i] for i in train_indices(len(trials), task.test)]
    test = trials[task.test]
    out: list[CellResult] = []
    crf = None
    for w in windows_for(task.feature_set, task.windows_s):
        X_train = [t.matrix(task.feature_set, w) for t in train]
        y_train = [t.y for t in train]
        X_test = test.matrix(task.feature_set, w)
        # Neighbouring windows change only the D block: the previous window's optimum starts this one.
        # (w = 0 drops the D block: a different width starts from zeros.)
        init = crf if crf is not None and crf.n_features_ == X_test.shape[1] else None
        crf = LinearChainCRF(l2=task.l2, max_iter=task.max_iter, tol=task.tol).fit(X_train, y_train, init=init)
        filt, prefix = online_labels(crf, X_test, test.observed)
        full = np.asarray(crf.predict(X_test))
        piecewise = recipe_crf("piecewise", max_iter=task.max_iter, tol=task.tol).fit(X_train, y_train)
        piecewise_filt, _ = online_labels(piecewise, X_test, test.observed)
        hold = CompletionHold.for_features(feature_names(test.feature_params(task.feature_set, w)))
        piecewise_held = piecewise_filt if hold is None else hold.labels(piecewise_filt, X_test, test.observed)
        tree = DecisionTreeBaseline(**task.tree_params).fit(X_train, y_train)
        tree_pred = np.asarray(tree.predict(X_test))
        for method, y_pred in (
            ("crf-online", filt),
            ("crf-prefix-viterbi", prefix),
            ("crf-full", full),
            ("crf-piecewise-online", piecewise_filt),
            ("crf-piecewise-held", piecewise_held),
            ("tree", tree_pred),
        ):
            out.append(
                CellResult(
                    test=task.test,
                    feature_set=task.feature_set,
                    w_s=float(w),
                    method=method,
                    score=score_sequence(test.y, y_pred, test.segment_start_index),
                    y_pred=np.asarray(y_pred, dtype=np.int8),
                )
            )
    return out


def _run_fold_star(args: tuple[FoldTask, Sequence[TrialFeatures]]) -> list[CellResult]:
    return run_fold(*args)


def _trial_features_star(args: tuple) -> TrialFeatures:
    truth, config, name = args
    return trial_features_from_truth(truth, config, name=name)


# --- aggregation -----------------------------------------------------------------------------------


def _std(values: Sequence[float]) -> float:
    return float(np.std(values)) if len(values) > 1 else 0.0


def aggregate(cells: Iterable[CellResult], n_folds: int) -> list[dict]:
    """Per (feature set, w, method): mean/std over folds of accuracy and per-fold mean TTCC, totals."""
    groups: dict[tuple[str, float, str], list[CellResult]] = {}
    for c in cells:
        groups.setdefault((c.feature_set, c.w_s, c.method), []).append(c)
    rows = []
    for (fs, w, method), group in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        group = sorted(group, key=lambda c: c.test)
        acc = [c.score.accuracy for c in group]
        fold_ttcc = [float(np.mean(c.score.ttcc_obs)) for c in group if c.score.segments]
        correct = [v for c in group for v in c.score.ttcc_correct_obs]
        every = [v for c in group for v in c.score.ttcc_obs]
        # The study measures TTCC "after a goal change": every segment but each sequence's first.
        changes = [v for c in group for v in c.score.ttcc_obs[1:]]
        never = sum(c.score.n_never_correct for c in group)
        segments = sum(c.score.segments for c in group)
        rows.append(
            {
                "feature_set": fs,
                "w_s": w,
                "method": method,
                "folds": len(group),
                "accuracy_mean": float(np.mean(acc)),
                "accuracy_std": _std(acc),
                "accuracy_per_fold": acc,
                "ttcc_mean_obs": float(np.mean(fold_ttcc)) if fold_ttcc else None,
                "ttcc_std_obs": _std(fold_ttcc) if fold_ttcc else None,
                "ttcc_correct_mean_obs": float(np.mean(correct)) if correct else None,
                "ttcc_median_obs": float(np.median(every)) if every else None,
                "ttcc_change_mean_obs": float(np.mean(changes)) if changes else None,
                "ttcc_per_fold_obs": fold_ttcc,
                "never_correct": never,
                "segments": segments,
                "complete": len(group) == n_folds,
            }
        )
    return rows


def selection_key(row: dict) -> tuple[float, float, float]:
    """Best = lowest mean TTCC (a goal never steadily correct counts its whole length), then the
    fewest such goals, then the highest accuracy."""
    ttcc = row["ttcc_mean_obs"] if row["ttcc_mean_obs"] is not None else math.inf
    return (ttcc, row["never_correct"] / max(row["segments"], 1), -row["accuracy_mean"])


def best_row(rows: Sequence[dict], method: str = "crf-online") -> dict | None:
    candidates = [r for r in rows if r["method"] == method and r["complete"]]
    return min(candidates, key=selection_key) if candidates else None


def find_row(rows: Sequence[dict], feature_set: str, w_s: float, method: str) -> dict | None:
    for r in rows:
        if r["feature_set"] == feature_set and r["w_s"] == w_s and r["method"] == method:
            return r
    return None


# --- the study ----------------------------------------------------------------------------------------


@dataclass(slots=True)
class StudyResult:
    """What `run_study` measured; `results` is exactly what results.json holds."""

    out_dir: Path
    results: dict
    trials: list[TrialFeatures]
    cells: list[CellResult]

    @property
    def best(self) -> dict | None:
        return self.results["best"]


def _check_args(feature_sets: Sequence[str], windows_s: Sequence[float], jobs: int, n_trials: int) -> None:
    unknown = [fs for fs in feature_sets if fs not in FEATURE_SETS]
    if unknown:
        raise ConfigError(f"unknown feature set {unknown[0]!r} (allowed: {', '.join(FEATURE_SETS)})")
    if not windows_s or any(not 0.0 <= float(w) <= 600.0 for w in windows_s):
        raise ConfigError(f"windows_s must be non-empty, each in [0, 600] seconds, got {list(windows_s)}")
    check_jobs(jobs)
    if n_trials < 2:
        raise ConfigError(f"leave-one-out needs at least 2 trials, got {n_trials}")


def _simulated_trial_features(args: tuple) -> TrialFeatures:
    scene_seed, goals, config, name = args
    from recordings.simulator import simulate_scene

    return trial_features_from_truth(simulate_scene(seed=scene_seed, goals=goals), config, name=name)


def simulate_trial_features(
    *, trials: int, goals: int, seed: int, config: PipelineConfig, jobs: int = 1, progress: bool = False
) -> list[TrialFeatures]:
    """Simulate position-level trials (as `recordings.simulator.position_trials`) and compute every
    feature block of each once, one trial per pool task."""
    from recordings.simulator import trial_seed

    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"trials must be an integer >= 1, got {trials!r}")
    items = [(trial_seed(seed, i), goals, config, f"trial{i}") for i in range(trials)]
    return ordered_map(_simulated_trial_features, items, jobs, desc="trials", progress=progress)


def features_of_truths(truths: Sequence, config: PipelineConfig, *, jobs: int = 1, progress: bool = False):
    items = [(t, config, f"trial{k}") for k, t in enumerate(truths)]
    return ordered_map(_trial_features_star, items, jobs, desc="features", progress=progress)


def run_study(
    out_dir: Path,
    *,
    truths: list | None = None,
    trials: int = 9,
    goals: int = 9,
    seed: int = 0,
    windows_s: Sequence[float] = DEFAULT_WINDOWS_S,
    feature_sets: Sequence[str] = DEFAULT_FEATURE_SETS,
    l2: float = DEFAULT_L2,
    max_iter: int = DEFAULT_MAX_ITER,
    tol: float = DEFAULT_TOL,
    jobs: int = 2,
    progress: bool = True,
    config: PipelineConfig | None = None,
    video_sequences: list[TrialFeatures] | None = None,
    video_dirs: Sequence[Path] | None = None,
    plots: bool = True,
    force: bool = False,
    config_path: Path | None = None,
) -> StudyResult:
    """LOOCV over trials for every feature set x window; writes report.md, results.json and figures.

    `truths`: position-level trials to use (default: `trials` simulated trials of `goals` goals from
    `seed`). `video_sequences` (or `video_dirs`, rendered scene folders run through perception with
    `sequences_from_videos`): after the sweep, the best setting is trained on all position-level
    trials and scored on-line on these, beside the same scenes' position-level features.
    A folder that already holds a report is refused unless `force`; `config_path` (the file `config`
    came from) must not be one of the report's files.
    """
    t0 = time.perf_counter()
    cpu0 = _cpu_s()
    config = config if config is not None else PipelineConfig.defaults()
    windows = tuple(float(w) for w in windows_s)
    n_trials = len(truths) if truths is not None else trials
    _check_args(feature_sets, windows, jobs, n_trials)
    scene_files: list[Path] = []
    if video_sequences is None and video_dirs:
        from tracking.evaluation import checked_scene_files

        # The scene folders are run only after the whole sweep: a bad one is refused now, before the
        # report folder is made, rather than minutes later.
        scene_files = checked_scene_files(video_dirs, truths_must_load=True)
    out_dir = prepare_out_dir(Path(out_dir), force=force, files=STUDY_FILES, inputs=(config_path, *scene_files))

    if truths is None:
        trial_feats = simulate_trial_features(
            trials=trials, goals=goals, seed=seed, config=config, jobs=jobs, progress=progress
        )
    else:
        trial_feats = features_of_truths(truths, config, jobs=jobs, progress=progress)
    t_features = time.perf_counter() - t0

    tasks = [
        FoldTask(test=k, feature_set=fs, windows_s=windows, l2=float(l2), max_iter=int(max_iter), tol=float(tol))
        for fs in feature_sets
        for k in range(len(trial_feats))
    ]
    # Longest first (more features, more windows) keeps both workers busy to the end.
    order = sorted(range(len(tasks)), key=lambda i: -_task_cost(tasks[i], trial_feats))
    # Ctrl-C keeps the folds already run: the report covers them and says how many there were.
    fold_out: list = []
    interrupted = False
    try:
        ordered_map(
            _run_fold_star, [(tasks[i], trial_feats) for i in order], jobs, desc="folds", progress=progress,
            done=fold_out,
        )
    except KeyboardInterrupt:
        if not fold_out:
            raise
        interrupted = True
    cells = [c for group in fold_out for c in group]
    stop = {"fold_tasks_done": len(fold_out), "fold_tasks": len(tasks)}
    t_sweep = time.perf_counter() - t0 - t_features

    rows = aggregate(cells, len(trial_feats))
    best = best_row(rows, "crf-online")
    evidence = [v for t in trial_feats for v in earliest_evidence_obs(t)]
    rate_hz = config.features.rate_hz
    results: dict = {
        "settings": {
            "trials": len(trial_feats),
            "goals": goals if truths is None else None,
            "seed": seed,
            "windows_s": list(windows),
            "feature_sets": list(feature_sets),
            "l2": float(l2),
            "piecewise_l2": PIECEWISE_L2,
            "evidence_scale": EVIDENCE_SCALE,
            "max_iter": int(max_iter),
            "tol": float(tol),
            "tree": _tree_settings(),
            "rate_hz": rate_hz,
            "jobs": jobs,
            "observations": int(sum(t.n_obs for t in trial_feats)),
        },
        "rows": rows,
        "best": None,
        "best_by_method": {},
        "earliest_evidence": {
            "mean_obs": float(np.mean(evidence)) if evidence else None,
            "std_obs": _std(evidence) if evidence else None,
            "segments": len(evidence),
        },
        "human_reference": dict(HUMAN_REFERENCE),
        "video": None,
        "interrupted": stop if interrupted else None,
        "runtime_s": {},
    }
    if best is not None:
        results["best"] = {
            "feature_set": best["feature_set"],
            "w_s": best["w_s"],
            **{m: find_row(rows, best["feature_set"], best["w_s"], m) for m in METHODS},
        }
    for m in METHODS:
        b = best_row(rows, m)
        if b is not None:
            results["best_by_method"][m] = b

    if not interrupted:
        try:
            results["video"] = _video_part(
                trial_feats, best, video_sequences, video_dirs, config, l2=l2, max_iter=max_iter, progress=progress
            )
        except KeyboardInterrupt:
            interrupted = True
            results["interrupted"] = {**stop, "stopped_in": "video"}

    results["runtime_s"] = {
        "features": round(t_features, 2),
        "sweep": round(t_sweep, 2),
        "total": round(time.perf_counter() - t0, 2),
        # This process plus finished pool workers: the wall time on an otherwise idle machine is
        # about cpu / jobs.
        "cpu": round(_cpu_s() - cpu0, 2),
    }
    (out_dir / "results.json").write_text(json.dumps(_json_ready(results), indent=1, sort_keys=True) + "\n")
    figures: list[str] = []
    if plots:
        from models.study_plots import write_figures

        figures = write_figures(out_dir, results, timing=_timing_examples(trial_feats, cells, best))
    (out_dir / "report.md").write_text(format_report(results, figures))
    if progress:
        print(_summary_line(results), file=sys.stderr)
    if interrupted:
        print(f"evaluate: {_interrupted_text(results['interrupted'])}; written to {out_dir}", file=sys.stderr)
        raise KeyboardInterrupt
    return StudyResult(out_dir=out_dir, results=results, trials=trial_feats, cells=cells)


def _interrupted_text(stop: dict) -> str:
    if stop.get("stopped_in") == "video":
        return "stopped during the through-video comparison, after the whole sweep; the report has no video part"
    return (
        f"stopped after {stop['fold_tasks_done']} of {stop['fold_tasks']} fold tasks (a fold of one feature set "
        "at every w); a row over fewer folds says how many, a best is chosen among complete rows only, and "
        "there is no video part"
    )


def _video_part(
    trial_feats: Sequence[TrialFeatures],
    best: dict | None,
    video_sequences: list[TrialFeatures] | None,
    video_dirs: Sequence[Path] | None,
    config: PipelineConfig,
    *,
    l2: float,
    max_iter: int,
    progress: bool,
) -> dict | None:
    """`run_study`'s through-video comparison at the best setting, None without videos or a best."""
    twins = None
    if video_sequences is None and video_dirs:
        from recordings.truth import load_truth

        video_sequences = sequences_from_videos(video_dirs, config, progress=progress)
        twins = [
            trial_features_from_truth(load_truth(Path(d) / "truth.json"), config, name=Path(d).name) for d in video_dirs
        ]
    if not video_sequences or best is None:
        return None
    return video_comparison(
        trial_feats, video_sequences, best["feature_set"], best["w_s"], l2=l2, max_iter=max_iter, position_twins=twins
    )


def _cpu_s() -> float:
    """CPU seconds of this process and of its waited-for children (the pool's workers)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _tree_settings() -> dict:
    from models.baselines import DecisionTreeBaseline

    tree = DecisionTreeBaseline()
    return {k: getattr(tree, k) for k in ("max_depth", "min_samples_leaf", "class_weight")}


def _task_cost(task: FoldTask, trials: Sequence[TrialFeatures]) -> float:
    width = sum(
        {
            "S": 5,
            "D": 5,
            "I": trials[0].indicator.shape[1],
            "P": trials[0].progress.shape[1],
            "E": trials[0].evidence.shape[1],
            "G": trials[0].gains.shape[1],
        }[b]
        for b in FEATURE_SETS[task.feature_set]
    )
    return width * len(windows_for(task.feature_set, task.windows_s))


def _timing_examples(
    trials: Sequence[TrialFeatures], cells: Sequence[CellResult], best: dict | None, count: int = TIMING_DIAGRAMS
) -> list[dict]:
    """Ground truth and each method's labels for the first `count` test trials at the best setting."""
    if best is None:
        return []
    out = []
    for k in range(min(count, len(trials))):
        picked = {
            c.method: c.y_pred
            for c in cells
            if c.test == k and c.feature_set == best["feature_set"] and c.w_s == best["w_s"]
        }
        if picked:
            out.append({"name": trials[k].name, "t_s": trials[k].t_s, "y_true": trials[k].y, "pred": picked})
    return out


# --- through perception -------------------------------------------------------------------------------


def sequences_from_videos(
    scene_dirs: Sequence[Path], config: PipelineConfig | None = None, *, progress: bool = False
) -> list[TrialFeatures]:
    """Rendered scene folders (video + truth.json) -> every feature block, computed through perception.

    Runs the pipeline's own stages (arena calibration, colour detection, tracking, push detection,
    features) on each video exactly as `boxintent process` does; labels come from the folder's
    ground truth at each observation time.
    """
    from models.dataset import ALL_BLOCKS_SET, first_move_indices, labels_at, segment_start_indices
    from models.dataset import Sequence as DataSequence
    from tracking.evaluation import scene_steps

    config = config if config is not None else PipelineConfig.defaults()
    params = FeatureParams(**{**_params_dict(config.features), "feature_set": ALL_BLOCKS_SET})
    run_config = config.replace(features=params)
    out = []
    for scene in scene_dirs:
        scene = Path(scene)
        truth, steps = scene_steps(scene, config=run_config)
        observations = [o for step in steps for o in step.observations]
        if not observations:
            raise InputError(f"{scene}: the video produced no observations")
        t_s = np.array([o.t_ns / NS_PER_S for o in observations])
        seq = DataSequence(
            X=np.array([o.values for o in observations], dtype=float),
            y=labels_at(truth, t_s),
            t_s=t_s,
            first_move_index=first_move_indices(truth, t_s),
            name=scene.name,
            observed=np.array([o.n_boxes != 0 for o in observations]),
        )
        out.append(trial_features_from_sequence(seq, params, segment_start_index=segment_start_indices(truth, t_s)))
        if progress:
            print(f"perception: {scene.name}: {len(observations)} observations", file=sys.stderr)
    return out


def _params_dict(params: FeatureParams) -> dict:
    return {k: getattr(params, k) for k in FeatureParams.__slots__}


def video_comparison(
    position_trials: Sequence[TrialFeatures],
    video_trials: Sequence[TrialFeatures],
    feature_set: str,
    w_s: float,
    *,
    l2: float,
    max_iter: int,
    position_twins: Sequence[TrialFeatures] | None = None,
) -> dict:
    """Train the given setting on all position-level trials; score on-line on the perception sequences.

    `position_twins`: the same scenes' position-level features (from their ground truth), so the
    difference isolates what perception costs.
    """
    from models.crf import LinearChainCRF

    model = LinearChainCRF(l2=l2, max_iter=max_iter).fit(
        [t.matrix(feature_set, w_s) for t in position_trials], [t.y for t in position_trials]
    )

    def score_all(trials: Sequence[TrialFeatures]) -> dict:
        scores = []
        for t in trials:
            filt, _ = online_labels(model, t.matrix(feature_set, w_s), t.observed)
            scores.append(score_sequence(t.y, filt, t.segment_start_index))
        ttcc = [v for s in scores for v in s.ttcc_obs]
        return {
            "scenes": len(scores),
            "accuracy_mean": float(np.mean([s.accuracy for s in scores])),
            "accuracy_per_scene": [s.accuracy for s in scores],
            "ttcc_mean_obs": float(np.mean(ttcc)) if ttcc else None,
            "never_correct": sum(s.n_never_correct for s in scores),
            "segments": sum(s.segments for s in scores),
        }

    out = {"feature_set": feature_set, "w_s": w_s, "perception": score_all(video_trials)}
    if position_twins:
        out["position_same_scenes"] = score_all(position_twins)
    return out


# --- report -----------------------------------------------------------------------------------------------


def _json_ready(value):
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _f(v, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def _pm(mean, std, digits: int = 3) -> str:
    if mean is None:
        return "–"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std is not None else f"{mean:.{digits}f}"


def _grid_table(rows: Sequence[dict], method: str, key: str, std_key: str | None, windows, sets, digits=3) -> str:
    return _table(rows, method, windows, sets, lambda r: _pm(r[key], r[std_key] if std_key else None, digits))


def _never_table(rows: Sequence[dict], method: str, windows, sets) -> str:
    return _table(rows, method, windows, sets, lambda r: f"{r['never_correct']}/{r['segments']}")


def _table(rows: Sequence[dict], method: str, windows, sets, cell) -> str:
    """Feature sets x windows markdown table; `cell(row)` formats one result."""
    head = "| set | " + " | ".join(f"w={w:g}" for w in windows) + " |"
    lines = [head, "|---|" + "---|" * len(windows)]
    for fs in sets:
        cells = []
        ran = any(r["feature_set"] == fs and r["method"] == method for r in rows)  # not, when interrupted
        for w in windows:
            r = find_row(rows, fs, w, method)
            if not ran:
                cells.append("not run")
            elif r is None:
                cells.append("=" if "D" not in FEATURE_SETS[fs] else "n/a")
            else:
                # A sweep stopped part-way leaves rows over fewer folds than the others.
                folds = "" if r["complete"] else f" ({r['folds']} fold{'s' if r['folds'] != 1 else ''})"
                cells.append(cell(r) + folds)
        lines.append(f"| {fs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_report(results: dict, figures: Sequence[str] = ()) -> str:
    s = results["settings"]
    rows = results["rows"]
    windows, sets = s["windows_s"], s["feature_sets"]
    rate = s["rate_hz"]
    lines = [
        "# Intent recognition study: leave-one-out over trials",
        "",
        f"{s['trials']} position-level trials ({s['observations']} observations at {rate:g} Hz), "
        f"seed {s['seed']}; CRF l2 = {s['l2']:g}, at most {s['max_iter']} L-BFGS iterations"
        + (
            f" (trained piecewise: l2 = {s['piecewise_l2']:g}, evidence scale {s['evidence_scale']:g})"
            if "piecewise_l2" in s
            else ""
        )
        + ". Each fold trains on every trial but one and tests on the one left out. Decision tree: "
        + ", ".join(f"{k} {v}" for k, v in s.get("tree", {}).items())
        + ".",
        "",
        "TTCC (time to correct classification) counts observations from a goal change to the first label "
        "that stays correct until the goal ends; it is averaged over a fold's goal segments, then mean ± std "
        f"over folds (1 observation = {1 / rate:g} s). Goals never steadily correct are counted separately "
        "(`never`). `n/a`: the set has no features at that window (w = 0 disables the D block); a set "
        "without D does not depend on w and is run once, at the smallest w (`=`: same as there).",
        "",
    ]
    if results.get("interrupted"):
        lines += [f"**Interrupted**: {_interrupted_text(results['interrupted'])}.", ""]
    best = results["best"]
    ev = results["earliest_evidence"]
    human = results["human_reference"]
    lines += ["## Best configuration (on-line CRF, by TTCC)", ""]
    if best is None:
        lines += ["No complete configuration.", ""]
    else:
        lines += [
            f"Feature set **{best['feature_set']}**, delta window **w = {best['w_s']:g} s**.",
            "",
            "| method | accuracy | TTCC (obs) | TTCC (s) | median TTCC | TTCC after a change | never correct |",
            "|---|---|---|---|---|---|---|",
        ]
        for m in METHODS:
            r = best.get(m)
            if r is None:
                continue
            ttcc_s = None if r["ttcc_mean_obs"] is None else r["ttcc_mean_obs"] / rate
            lines.append(
                f"| {m} | {_pm(r['accuracy_mean'], r['accuracy_std'])} | "
                f"{_pm(r['ttcc_mean_obs'], r['ttcc_std_obs'], 2)} | {_f(ttcc_s)} | "
                f"{_f(r.get('ttcc_median_obs'), 3)} | {_f(r.get('ttcc_change_mean_obs'), 3)} | "
                f"{r['never_correct']}/{r['segments']} |"
            )
        lines += [
            f"| human (study, Table I) | {human['accuracy']:.2f} ± {human['accuracy_std']:.3f} | "
            f"{human['ttcc_obs']:.1f} ± {human['ttcc_std_obs']:.2f} | {human['ttcc_obs'] / 2.0:.2f} (at 2 Hz) "
            "| – | – | – |",
            f"| earliest evidence (first box motion) | – | {_pm(ev['mean_obs'], ev['std_obs'], 2)} | "
            f"{_f(None if ev['mean_obs'] is None else ev['mean_obs'] / rate)} | – | – | – |",
            "",
            "TTCC is the mean over all goal segments (each trial's first goal included: it starts from a random "
            "layout, with no finished goal to rule out); the median and the mean over the segments that follow a "
            "goal change (the study's wording) are shown beside it.",
            "",
        ]
    lines += [
        "### Best setting per method",
        "",
        "| method | set | w (s) | accuracy | TTCC (obs) | never |",
        "|---|---|---|---|---|---|",
    ]
    for m, r in results["best_by_method"].items():
        lines.append(
            f"| {m} | {r['feature_set']} | {r['w_s']:g} | {_pm(r['accuracy_mean'], r['accuracy_std'])} | "
            f"{_pm(r['ttcc_mean_obs'], r['ttcc_std_obs'], 2)} | {r['never_correct']}/{r['segments']} |"
        )
    lines.append("")
    sections = [
        ("Accuracy, on-line CRF (filter)", "crf-online", "accuracy_mean", "accuracy_std", 3),
        ("Accuracy, full-sequence CRF (Viterbi)", "crf-full", "accuracy_mean", "accuracy_std", 3),
        ("Accuracy, on-line CRF, piecewise", "crf-piecewise-online", "accuracy_mean", "accuracy_std", 3),
        ("Accuracy, decision tree", "tree", "accuracy_mean", "accuracy_std", 3),
        ("TTCC (observations), on-line CRF", "crf-online", "ttcc_mean_obs", "ttcc_std_obs", 1),
        ("TTCC (observations), on-line CRF, prefix Viterbi", "crf-prefix-viterbi", "ttcc_mean_obs", "ttcc_std_obs", 1),
        ("TTCC (observations), on-line CRF, piecewise", "crf-piecewise-online", "ttcc_mean_obs", "ttcc_std_obs", 1),
        ("TTCC (observations), decision tree", "tree", "ttcc_mean_obs", "ttcc_std_obs", 1),
    ]
    for title, method, key, std_key, digits in sections:
        lines += [f"## {title}", "", _grid_table(rows, method, key, std_key, windows, sets, digits), ""]
    for title, method in (
        ("Goals never steadily correct, on-line CRF", "crf-online"),
        ("Goals never steadily correct, decision tree", "tree"),
    ):
        lines += [f"## {title}", "", _never_table(rows, method, windows, sets), ""]
    video = results.get("video")
    if video:
        lines += [
            "## Through perception (rendered videos)",
            "",
            f"Setting {video['feature_set']}, w = {video['w_s']:g} s, trained on all position-level trials.",
            "",
            "| input | scenes | on-line accuracy | TTCC (obs) | never |",
            "|---|---|---|---|---|",
        ]
        for key, label in (
            ("perception", "video through perception"),
            ("position_same_scenes", "same scenes, true positions"),
        ):
            v = video.get(key)
            if v:
                lines.append(
                    f"| {label} | {v['scenes']} | {v['accuracy_mean']:.3f} | {_f(v['ttcc_mean_obs'])} | "
                    f"{v['never_correct']}/{v['segments']} |"
                )
        if best is not None and best.get("crf-online"):
            lines.append(
                f"| position-level LOOCV (above) | {s['trials']} | "
                f"{best['crf-online']['accuracy_mean']:.3f} | {_f(best['crf-online']['ttcc_mean_obs'])} | "
                f"{best['crf-online']['never_correct']}/{best['crf-online']['segments']} |"
            )
        lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures] + [""]
    rt = results["runtime_s"]
    lines += [
        f"Runtime: {rt.get('total', 0):.1f} s (features {rt.get('features', 0):.1f} s, sweep "
        f"{rt.get('sweep', 0):.1f} s) with {s['jobs']} worker(s); CPU time {rt.get('cpu', 0):.1f} s.",
        "",
    ]
    return "\n".join(lines)


def _summary_line(results: dict) -> str:
    best = results["best"]
    if best is None:
        return "evaluate: no complete configuration"
    on = best["crf-online"]
    line = (
        f"evaluate: best on-line {best['feature_set']} w={best['w_s']:g}s: accuracy {on['accuracy_mean']:.3f}, "
        f"TTCC {_f(on['ttcc_mean_obs'])} obs, never correct {on['never_correct']}/{on['segments']}; "
        f"{results['runtime_s']['total']:.0f} s"
    )
    video = results.get("video") or {}
    through, same = video.get("perception"), video.get("position_same_scenes")
    if through:
        line += (
            f"\nevaluate: through perception ({through['scenes']} video{'s' if through['scenes'] != 1 else ''}): "
            f"on-line accuracy {through['accuracy_mean']:.3f}, TTCC {_f(through['ttcc_mean_obs'])} obs"
            + (f"; same scenes on true positions {same['accuracy_mean']:.3f}" if same else "")
        )
    return line
