"""Finding and loading the intent model that matches the pipeline's feature configuration."""

from __future__ import annotations

import hashlib
from pathlib import Path

from pipeline.config import PipelineConfig
from pipeline.errors import InputError
from pipeline.records import LABELS

DEFAULT_MODEL_PATH = Path(__file__).resolve().parent.parent / "models" / "default_model.npz"


def features_config(config: PipelineConfig) -> dict:
    """The JSON-able description of the features `config` computes (stored inside every model)."""
    from models.features import FeatureExtractor

    return FeatureExtractor(config.features).config()


def load_model(path: Path | None, config: PipelineConfig):
    """Load a CRF (the shipped one when `path` is None) and check it was trained on the features
    this configuration computes; a mismatch is a ConfigError naming the differing key."""
    from models.crf import LinearChainCRF

    model_path = Path(path) if path else DEFAULT_MODEL_PATH
    model = LinearChainCRF.load(model_path)
    check_label_classes(model.classes_, model_path)
    model.check_feature_config(features_config(config))
    return model


def check_label_classes(classes, path: Path) -> None:
    """InputError unless every model class is an index into LABELS. The CRF itself takes any
    integer labels (its load checks only that they are distinct); the pipeline reads them as
    goal indices, so a class outside LABELS would have no goal to stand for."""
    outside = [int(c) for c in classes if not 0 <= int(c) < len(LABELS)]
    if outside:
        raise InputError(
            f"{path}: model classes {[int(c) for c in classes]} include {outside}, not a goal label index "
            f"(0..{len(LABELS) - 1}: {', '.join(LABELS)})"
        )


def model_identity(model, path: Path | None) -> dict:
    """What a log records about the model: where it came from, its file's SHA-256 and what it was
    trained on."""
    return {
        "path": str(path) if path else "default",
        "sha256": model_file_sha256(path),
        "classes": [int(c) for c in model.classes_],
        "feature_config": model.feature_config_,
    }


def model_file_sha256(path: Path | None) -> str:
    """SHA-256 of a model file (the shipped one when `path` is None), hex."""
    return hashlib.sha256(Path(path or DEFAULT_MODEL_PATH).read_bytes()).hexdigest()


def changed_model_warning(logged: dict, model_path: Path | None) -> str | None:
    """Why a replay with `model_path` (None: the shipped model) may not reproduce the run whose log
    recorded the model identity `logged` (`model_identity`), or None. Judged on the file's SHA-256
    (a log made before it was recorded: on the path as given)."""
    was, sha = logged.get("path"), logged.get("sha256")
    now = str(model_path) if model_path else "default"
    if isinstance(sha, str):
        if sha == model_file_sha256(model_path):
            return None
    elif not isinstance(was, str) or was == now:
        return None
    if was == now:
        return f"{_model_name(now)} has changed since the log was made (retrained or upgraded)"
    hint = f" (pass --model {was} to replay with it)" if model_path is None and isinstance(was, str) else ""
    return f"the log was made with {_model_name(was)}, this replay uses {_model_name(now)}{hint}"


def _model_name(path: object) -> str:
    return "the shipped model" if path == "default" else f"the model {path}"
