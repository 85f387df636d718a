"""Loading the shipped leg classifier (services/base/leg_model.npz) and building detector presets.

Shell side: this reads a file; the pure detector gets the arrays.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from anchorbot.services.base.leg_classifier import TreeEnsemble
from anchorbot.services.base.leg_detection import (
    DEFAULT_PRESET,
    FEATURE_NAMES,
    LEARNED_GATES,
    PAPER_PARAMS,
    PRESET_NAMES,
    LegDetector,
    LegParams,
)
from anchorbot.services.base.leg_motion import MOTION_FEATURES, ScanMotion

MODEL_PATH = Path(__file__).with_name("leg_model.npz")
FORMAT = "tree-ensemble-1"
_ARRAYS = ("roots", "feature", "threshold", "left", "right", "value", "knots_x", "knots_y")


class LegModelError(ValueError):
    """A leg model file that is missing or does not fit this detector."""


def save_model(path: Path, model: TreeEnsemble, params: LegParams, provenance: dict,
               motion_lag_s: float = 0.0, motion_names: tuple[str, ...] = MOTION_FEATURES) -> None:
    """Write the model arrays + gates/threshold (npz) and a human-readable provenance json beside it;
    `motion_lag_s` > 0: the model also splits on leg_motion's MOTION_FEATURES against a scan that old."""
    path = Path(path)
    names = FEATURE_NAMES + (motion_names if motion_lag_s > 0 else ())
    np.savez_compressed(path, format=np.array(FORMAT), roots=model.roots.astype(np.int32),
                        feature=model.feature.astype(np.int16), threshold=model.threshold,
                        left=model.left.astype(np.int32), right=model.right.astype(np.int32), value=model.value,
                        knots_x=model.knots_x, knots_y=model.knots_y, bias=np.array(model.bias),
                        mean_of_trees=np.array(model.mean_of_trees), feature_names=np.array(names),
                        params=np.array(params.model_dump_json()), motion_lag_s=np.array(float(motion_lag_s)))
    path.with_suffix(".json").write_text(json.dumps(provenance, indent=1, sort_keys=True) + "\n")


def load_model(path: Path = MODEL_PATH) -> tuple[TreeEnsemble, LegParams]:
    """The ensemble (its feature_names say whether it needs the motion columns) and its gates."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise LegModelError(f"{path}: cannot read leg model ({exc}); run `anchorbot train-legs`") from None
    with z:
        fmt = str(z["format"]) if "format" in z.files else "oblivious (old)"
        if fmt != FORMAT:
            raise LegModelError(f"{path}: model format {fmt!r}, this detector reads {FORMAT!r}; "
                                "run `anchorbot train-legs`")
        names = tuple(str(n) for n in z["feature_names"])
        if names not in (FEATURE_NAMES, FEATURE_NAMES + MOTION_FEATURES):
            raise LegModelError(f"{path}: trained on features {names}, detector computes {FEATURE_NAMES} "
                                f"(and the motion columns {MOTION_FEATURES})")
        lag_s = float(z["motion_lag_s"]) if "motion_lag_s" in z.files else 0.0
        if (lag_s > 0.0) != (len(names) > len(FEATURE_NAMES)) or not lag_s < 10.0:
            raise LegModelError(f"{path}: motion lag {lag_s} s does not fit its features {names[len(FEATURE_NAMES):]}")
        try:
            model = TreeEnsemble(*(z[k] for k in _ARRAYS[:6]), bias=float(z["bias"]),  # type: ignore[misc]
                                 mean_of_trees=bool(z["mean_of_trees"]), knots_x=z["knots_x"], knots_y=z["knots_y"],
                                 feature_names=names, motion_lag_s=lag_s)
        except ValueError as exc:
            raise LegModelError(f"{path}: {exc}") from None
        if model.n_nodes and (model.feature.max() >= len(names) or model.feature.min() < 0):
            raise LegModelError(f"{path}: a split uses a feature column outside 0..{len(names) - 1}")
        params = LegParams.model_validate_json(str(z["params"]))
    return model, params


def motion_of(model: TreeEnsemble) -> ScanMotion | None:
    """The detector's scan memory a model needs (its motion columns), or None."""
    return ScanMotion(model.motion_lag_s) if model.motion_lag_s > 0.0 else None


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
        return LegDetector(params, model, name="learned", motion=motion_of(model))
    raise LegModelError(f"unknown leg preset {preset!r}; choose one of {', '.join(PRESET_NAMES)}")


__all__ = ["MODEL_PATH", "LegModelError", "load_model", "make_detector", "save_model", "LEARNED_GATES"]
