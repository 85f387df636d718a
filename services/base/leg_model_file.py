"""Loading the shipped leg classifier (services/base/leg_model.npz) and building detector presets.

Shell side: this reads a file; the pure detector gets the arrays.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from services.base.leg_classifier import ObliviousBoost
from services.base.leg_detection import (DEFAULT_PRESET, FEATURE_NAMES, LEARNED_GATES, PAPER_PARAMS,
                                         PRESET_NAMES, LegDetector, LegParams)

MODEL_PATH = Path(__file__).with_name("leg_model.npz")


class LegModelError(ValueError):
    """A leg model file that is missing or does not fit this detector."""


def save_model(path: Path, model: ObliviousBoost, params: LegParams, provenance: dict) -> None:
    """Write the model arrays + gates/threshold (npz) and a human-readable provenance json beside it."""
    path = Path(path)
    np.savez_compressed(path, feature=model.feature.astype(np.int16),
                        threshold=model.threshold.astype(np.float64), leaf=model.leaf.astype(np.float64),
                        bias=np.array(model.bias), feature_names=np.array(FEATURE_NAMES),
                        params=np.array(params.model_dump_json()))
    path.with_suffix(".json").write_text(json.dumps(provenance, indent=1, sort_keys=True) + "\n")


def load_model(path: Path = MODEL_PATH) -> tuple[ObliviousBoost, LegParams]:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise LegModelError(f"{path}: cannot read leg model ({exc}); run `anchorbot train-legs`") from None
    with z:
        names = tuple(str(n) for n in z["feature_names"])
        if names != FEATURE_NAMES:
            raise LegModelError(f"{path}: trained on features {names}, detector computes {FEATURE_NAMES}")
        model = ObliviousBoost(z["feature"].astype(np.intp), z["threshold"], z["leaf"],
                               float(z["bias"]), names)
        params = LegParams.model_validate_json(str(z["params"]))
    return model, params


def make_detector(preset: str = DEFAULT_PRESET, model_path: Path = MODEL_PATH,
                  **overrides: float) -> LegDetector:
    """A detector by preset name: 'paper' (the paper's rule) or 'learned' (gates + shipped model)."""
    if preset == "paper":
        return LegDetector(PAPER_PARAMS.model_copy(update=overrides) if overrides else PAPER_PARAMS,
                           name="paper")
    if preset == "learned":
        model, params = load_model(model_path)
        if overrides:
            params = LegParams.model_validate({**params.model_dump(), **overrides})
        return LegDetector(params, model, name="learned")
    raise LegModelError(f"unknown leg preset {preset!r}; choose one of {', '.join(PRESET_NAMES)}")


__all__ = ["MODEL_PATH", "LegModelError", "load_model", "make_detector", "save_model", "LEARNED_GATES"]
