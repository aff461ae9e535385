"""Finding and loading the intent model that matches the pipeline's feature configuration."""

from __future__ import annotations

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
    """What a log records about the model: where it came from and what it was trained on."""
    return {
        "path": str(path) if path else "default",
        "classes": [int(c) for c in model.classes_],
        "feature_config": model.feature_config_,
    }
