"""Reading and writing the face model file (face spaces for detection and identification): the shell
around the pure eigenface module. The project ships services/vision/face_model.npz."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from anchorbot.services.vision.eigenface import FaceSpace
from anchorbot.services.vision.face_verifier import CELL, FaceVerifier

SHIPPED_MODEL = Path(__file__).with_name("face_model.npz")
SPACES = ("detect", "identify")


def save_face_model(path: Path, spaces: dict[str, FaceSpace], provenance: dict,
                    verifier: FaceVerifier | None = None) -> None:
    """Write the face spaces (and the detection verifier) to `path` (npz, compressed) and the
    provenance next to it (.json)."""
    arrays = {}
    if verifier is not None:
        arrays["verifier_weights"] = verifier.weights.astype(np.float32)
        arrays["verifier_bias"] = np.float64(verifier.bias)
        arrays["verifier_feature_mean"] = verifier.feature_mean.astype(np.float32)
        arrays["verifier_feature_scale"] = verifier.feature_scale.astype(np.float32)
        arrays["verifier_threshold"] = np.float64(verifier.threshold)
        arrays["verifier_features"] = np.array(verifier.features)
        arrays["verifier_cell_px"] = np.int64(verifier.cell_px)
        if verifier.gate_weights is not None:
            arrays["verifier_gate_weights"] = verifier.gate_weights.astype(np.float32)
            arrays["verifier_gate_bias"] = np.float64(verifier.gate_bias)
            arrays["verifier_gate_threshold"] = np.float64(verifier.gate_threshold)
    for name, s in spaces.items():
        meta = dict(s.meta)
        bg = meta.pop("background", None)
        if bg is not None:     # the identification space's universal background model
            arrays[f"{name}_background_weights"] = np.asarray(bg.weights, np.float32)
            arrays[f"{name}_background_means"] = np.asarray(bg.means, np.float32)
            arrays[f"{name}_background_variances"] = np.asarray(bg.variances, np.float32)
            arrays[f"{name}_background_offset"] = np.float64(meta.pop("background_offset", 0.0))
        arrays[f"{name}_mean"] = s.mean.astype(np.float32)
        arrays[f"{name}_basis"] = s.basis.astype(np.float32)
        arrays[f"{name}_eigenvalues"] = s.eigenvalues.astype(np.float32)
        arrays[f"{name}_threshold"] = np.float64(s.residual_threshold)
        arrays[f"{name}_preprocessing"] = np.array(s.preprocessing)
        arrays[f"{name}_meta"] = np.array(json.dumps(meta))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    path.with_suffix(".json").write_text(json.dumps(provenance, indent=2, sort_keys=True) + "\n")


def load_face_model(path: Path = SHIPPED_MODEL) -> dict[str, FaceSpace]:
    """The face spaces in a model file, by name ("detect", "identify"); an identification space's
    universal background model comes in its meta as "background" (PersonModel) and
    "background_offset"."""
    from anchorbot.services.vision.identification import PersonModel

    with np.load(Path(path), allow_pickle=False) as z:
        names = sorted({k.rsplit("_", 1)[0] for k in z.files if k.endswith("_basis")})
        out = {}
        for n in names:
            out[n] = FaceSpace(
                mean=z[f"{n}_mean"], basis=z[f"{n}_basis"], eigenvalues=z[f"{n}_eigenvalues"],
                residual_threshold=float(z[f"{n}_threshold"]),
                preprocessing=str(z[f"{n}_preprocessing"]),
                meta=json.loads(str(z[f"{n}_meta"])))
            if f"{n}_background_means" in z.files:
                out[n].meta["background"] = PersonModel(
                    "background", z[f"{n}_background_weights"].astype(np.float64),
                    z[f"{n}_background_means"].astype(np.float64),
                    z[f"{n}_background_variances"].astype(np.float64))
                out[n].meta["background_offset"] = float(z[f"{n}_background_offset"])
    return out


def load_face_verifier(path: Path = SHIPPED_MODEL) -> FaceVerifier | None:
    """The second-stage detection verifier stored in a model file (None for older files)."""
    with np.load(Path(path), allow_pickle=False) as z:
        if "verifier_weights" not in z.files:
            return None
        gate = {}
        if "verifier_gate_weights" in z.files:
            gate = dict(gate_weights=z["verifier_gate_weights"], gate_bias=float(z["verifier_gate_bias"]),
                        gate_threshold=float(z["verifier_gate_threshold"]))
        kind = str(z["verifier_features"]) if "verifier_features" in z.files else "window"
        cell = int(z["verifier_cell_px"]) if "verifier_cell_px" in z.files else CELL
        return FaceVerifier(z["verifier_weights"], float(z["verifier_bias"]), z["verifier_feature_mean"],
                            z["verifier_feature_scale"], float(z["verifier_threshold"]), **gate, features=kind,
                            cell_px=cell)


SHIPPED_SKIN = Path(__file__).with_name("skin_locus.json")


def load_skin_prior(path: Path = SHIPPED_SKIN):
    """(SkinLocus, global SkinGaussian) from the shipped skin_locus.json."""
    from anchorbot.services.vision.skin_model import SkinGaussian, SkinLocus

    d = json.loads(Path(path).read_text())
    lc = d["locus"]
    locus = SkinLocus(tuple(lc["upper"]), tuple(lc["lower"]), lc["white_radius"], lc["r_min"], lc["r_max"])
    g = d["global_model"]
    return locus, SkinGaussian(np.array(g["mean_rg"]), np.array(g["cov_rg"]))
