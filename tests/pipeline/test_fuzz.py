"""Property-based fuzzing of the readers users feed files to, and of the maths on degenerate input.

Readers (config, timeline CSV, ground truth, MCAP log) either succeed or raise the project's
own `BoxIntentError`; nothing else may escape, since the CLI shows anything else as a traceback.
The CRF and the features never produce NaN. Example counts are bounded and generation is
derandomised, so the file runs quickly and the same way every time.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from pipeline.config import SECTIONS, PipelineConfig, config_from_dict, load_config, section_type
from pipeline.errors import BoxIntentError
from pipeline.records import COLORS, NS_PER_S, ActivePush, PushEvent, SceneSnapshot
from tests.conftest import run_cli

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
# Known failures are reported as found, without spending time shrinking them.
FUZZ_NO_SHRINK = settings(FUZZ, phases=(Phase.explicit, Phase.generate))


def _succeeds_or_project_error(fn, *args):
    """Call fn; a BoxIntentError is an acceptable outcome, any other exception fails the test."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(*args)
    except BoxIntentError as exc:
        assert str(exc) and "\n" not in str(exc).strip(), repr(exc)
        return None


# --- inputs made once ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_run(short_scene, tmp_path_factory) -> Path:
    """A real, small `process` run: 40 frames, no images in the log."""
    out = tmp_path_factory.mktemp("fuzz_run") / "run"
    result = run_cli("process", str(short_scene / "scene.mp4"), "--out", str(out), "--quiet", "--max-frames", "40",
                     "--log-images", "0")
    assert result.returncode == 0, result.stderr
    return out


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_scratch")


def _corrupt(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    """XOR bytes at (position mod len, bit) pairs, then optionally keep only the first `cut` bytes."""
    buf = bytearray(data)
    for pos, bit in flips:
        buf[pos % len(buf)] ^= 1 << bit
    if cut is not None:
        buf = buf[: cut % (len(buf) + 1)]
    return bytes(buf)


flips_st = st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 7)), min_size=1, max_size=6)
cut_st = st.none() | st.integers(0, 2**31)


# --- configuration --------------------------------------------------------------------------------


def _field_names() -> dict[str, list[str]]:
    return {name: [f.name for f in fields(section_type(name)) if f.init] for name in SECTIONS}


scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@st.composite
def config_dicts(draw) -> dict:
    """TOML-ish dicts: real sections and keys (mostly) with random values, plus some unknown keys."""
    names = _field_names()
    out: dict = {}
    for section in draw(st.lists(st.sampled_from([*SECTIONS, "bogus"]), max_size=4, unique=True)):
        if section == "bogus" or draw(st.integers(0, 9)) == 0:
            out[section] = draw(values)
            continue
        keys = draw(st.lists(st.sampled_from([*names[section], "no_such_key"]), max_size=3, unique=True))
        out[section] = {k: draw(values) for k in keys}
    return out


@st.composite
def mutated_defaults(draw) -> dict:
    """The full default configuration with one key replaced by a random value."""
    data = PipelineConfig.defaults().to_dict()
    section = draw(st.sampled_from(list(SECTIONS)))
    key = draw(st.sampled_from(sorted(data[section])))
    data[section][key] = draw(values)
    return data


@FUZZ
@given(config_dicts())
def test_config_from_dict_random_dicts(data):
    result = _succeeds_or_project_error(config_from_dict, data)
    assert result is None or isinstance(result, PipelineConfig)


@FUZZ
@given(mutated_defaults())
def test_config_from_dict_one_bad_key_in_a_full_config(data):
    result = _succeeds_or_project_error(config_from_dict, data)
    if result is not None:  # what loads must round-trip
        assert config_from_dict(result.to_dict()) == result


@FUZZ
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_load_config_random_bytes(scratch, data):
    path = scratch / "random.toml"
    path.write_bytes(data)
    result = _succeeds_or_project_error(load_config, path)
    assert result is None or isinstance(result, PipelineConfig)


@FUZZ
@given(flips_st, cut_st)
def test_load_config_corrupted_default_file(scratch, flips, cut):
    from pipeline.config import config_to_toml

    path = scratch / "corrupted.toml"
    path.write_bytes(_corrupt(config_to_toml(PipelineConfig.defaults()).encode(), flips, cut))
    _succeeds_or_project_error(load_config, path)


# --- timeline CSV, ground truth -----------------------------------------------------------------


@FUZZ
@given(flips_st, cut_st)
def test_read_timeline_corrupted(small_run, scratch, flips, cut):
    from pipeline.csv_sinks import read_timeline

    path = scratch / "timeline.csv"
    path.write_bytes(_corrupt((small_run / "timeline.csv").read_bytes(), flips, cut))
    result = _succeeds_or_project_error(read_timeline, path)
    if result is not None:
        assert all(e.label in ("to-line", "to-wall", "to-groups") and len(e.p) == 3 for e in result)


def test_read_timeline_round_trip(small_run):
    from pipeline.csv_sinks import read_timeline

    rows = (small_run / "timeline.csv").read_text().splitlines()[1:]
    estimates = read_timeline(small_run / "timeline.csv")
    assert len(estimates) == len(rows) > 0
    assert [f"{e.t_ns / NS_PER_S:.3f}" for e in estimates] == [r.split(",")[0] for r in rows]


@FUZZ
@given(flips_st, cut_st)
def test_load_truth_corrupted_bytes(short_scene, scratch, flips, cut):
    from recordings.truth import load_truth

    path = scratch / "truth.json"
    path.write_bytes(_corrupt((short_scene / "truth.json").read_bytes(), flips, cut))
    _succeeds_or_project_error(load_truth, path)


TRUTH_FIELDS = ("seed", "rate_hz", "arena_radius_m", "boxes", "t_s", "goal_index", "goal_segments", "pushes", "video")
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


@FUZZ_NO_SHRINK
@given(st.sampled_from(TRUTH_FIELDS), json_values)
@example("seed", math.inf)
def test_load_truth_mutated_fields(short_scene, scratch, key, value):
    from recordings.truth import load_truth

    doc = json.loads((short_scene / "truth.json").read_text())
    doc[key] = value
    path = scratch / "mutated_truth.json"
    path.write_text(json.dumps(doc))
    _succeeds_or_project_error(load_truth, path)


# --- MCAP log -----------------------------------------------------------------------------------


def _read_everything(path: Path) -> int:
    from pipeline.mcap_read import read_log

    return sum(1 for _ in read_log(path))


@FUZZ
@given(st.integers(0, 2**31))
def test_read_log_truncated_anywhere(small_run, scratch, cut):
    data = (small_run / "run.mcap").read_bytes()
    path = scratch / "cut.mcap"
    path.write_bytes(data[: cut % (len(data) + 1)])
    _succeeds_or_project_error(_read_everything, path)


@settings(FUZZ_NO_SHRINK, max_examples=40)
@given(flips_st)
def test_read_log_byte_flips(small_run, scratch, flips):
    path = scratch / "flipped.mcap"
    path.write_bytes(_corrupt((small_run / "run.mcap").read_bytes(), flips, None))
    _succeeds_or_project_error(_read_everything, path)


# --- CRF and features on degenerate input -------------------------------------------------------


@pytest.fixture(scope="module")
def model():
    from pipeline.model_io import load_model

    return load_model(None, PipelineConfig.defaults())


def test_crf_zero_length_sequences(model):
    d, m = model.n_features_, len(model.classes_)
    empty = np.zeros((0, d))
    assert model.predict(empty).shape == (0,)
    marg = model.predict_marginals(empty)
    assert marg.shape == (0, m) and np.isfinite(marg).all()
    assert model.predict([empty, empty])[1].shape == (0,)


@FUZZ
@given(
    st.integers(1, 12),
    st.floats(-1e6, 1e6, allow_nan=False),
    st.sampled_from(["constant", "one_hot", "alternating"]),
)
def test_crf_marginals_finite_on_degenerate_sequences(model, t_len, scale, kind):
    d = model.n_features_
    if kind == "constant":
        x = np.full((t_len, d), scale)
    elif kind == "one_hot":
        x = np.zeros((t_len, d))
        x[:, t_len % d] = scale
    else:
        x = np.where(np.arange(t_len)[:, None] % 2 == 0, scale, -scale) * np.ones((1, d))
    p = model.predict_marginals(x)
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-9)
    decoder = model.online("filter")
    for row in x:
        q = decoder.step(row)
        assert np.isfinite(q).all() and abs(q.sum() - 1.0) < 1e-9


def test_crf_fit_on_constant_features_and_one_label():
    from models.crf import LinearChainCRF

    x = [np.zeros((5, 3)), np.ones((1, 3))]
    y = [np.zeros(5, dtype=int), np.zeros(1, dtype=int)]
    crf = LinearChainCRF(max_iter=20).fit(x, y)
    p = crf.predict_marginals(np.zeros((4, 3)))
    assert np.isfinite(p).all()
    assert np.isfinite(crf.online().step(np.full(3, 7.0))).all()


R_M = 1.5
special_xy = st.sampled_from(
    [(0.0, 0.0), (R_M, 0.0), (0.0, -R_M), (-R_M / math.sqrt(2), R_M / math.sqrt(2)), (0.3, 0.3), (R_M * 1.05, 0.0)]
)


@st.composite
def degenerate_scenes(draw) -> list[SceneSnapshot]:
    """A few snapshots of boxes on special points (centre, exactly on the wall, all at one point, one
    per colour, none), with zero-length and ordinary pushes and an active push."""
    n = draw(st.integers(0, 7))
    same = draw(st.booleans())
    point = draw(special_xy)
    xy = [point if same else draw(special_xy) for _ in range(n)]
    colors = tuple(draw(st.sampled_from(COLORS)) for _ in range(n)) if n > 3 else COLORS[:n]
    ids = tuple(range(n))
    pushes: list[PushEvent] = []
    for k in range(draw(st.integers(0, 5))):
        tid = draw(st.integers(0, max(n - 1, 0)))
        start, end = draw(special_xy), draw(special_xy)
        color = colors[tid] if n else "red"
        pushes.append(PushEvent(tid, color, k * NS_PER_S, k * NS_PER_S + NS_PER_S // 2, start, end))
    active: tuple[ActivePush, ...] = ()
    if draw(st.booleans()):
        tid = draw(st.integers(0, n + 1))  # may be a box that is not among the tracks
        color = colors[tid] if tid < n else "blue"
        active = (ActivePush(tid, color, 0, draw(special_xy), draw(special_xy), (0.0, 0.0)),)
    snaps = []
    for k in range(draw(st.integers(1, 6))):
        snaps.append(
            SceneSnapshot(
                t_ns=k * NS_PER_S // 2,
                track_ids=ids,
                colors=colors,
                xy_m=np.array(xy, dtype=float).reshape(-1, 2),
                v_mps=np.zeros((n, 2)),
                pushes=tuple(pushes[: k + 1]),
                active=active,
                arena_radius_m=R_M,
            )
        )
    return snaps


@settings(FUZZ, max_examples=150)
@given(degenerate_scenes())
def test_features_finite_on_degenerate_scenes(model, snaps):
    from models.features import FeatureExtractor

    extractor = FeatureExtractor(PipelineConfig.defaults().features)
    decoder = model.online("filter")
    for snap in snaps:
        obs = extractor.step(snap)
        assert obs.values.shape == (len(extractor.names),)
        assert np.isfinite(obs.values).all(), dict(zip(extractor.names, obs.values, strict=True))
        p = decoder.step(obs.values)
        assert np.isfinite(p).all()


def test_crf_marginals_on_extreme_features_raise_no_numpy_warning(model):
    x = np.full((3, model.n_features_), 1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        p = model.predict_marginals(x)
    assert np.isfinite(p).all()
