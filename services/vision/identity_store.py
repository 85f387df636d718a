"""Saving and loading the enrolled people (samples and fitted mixtures) of a FaceIdentifier: the file
shell around the pure identification module (npz arrays + a json index in the same file)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from anchorbot.services.vision.identification import FaceIdentifier, PersonModel


def save_identities(path: Path, ident: FaceIdentifier) -> None:
    """Write atomically (temporary file, then rename) so a crash never leaves half a file. The file
    holds people's faces: mode 0600, and a directory it creates is 0700 (issue 14)."""
    arrays = {"eigenvalues": np.asarray(ident.eigenvalues)}
    names = ident.names
    for i, n in enumerate(names):
        m = ident.models[n]
        arrays[f"p{i}_weights"], arrays[f"p{i}_means"], arrays[f"p{i}_variances"] = m.weights, m.means, m.variances
        arrays[f"p{i}_samples"] = ident.samples.get(n, np.zeros((0, m.means.shape[1])))
    arrays["index"] = np.array(json.dumps(names))
    path = Path(path)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # an older temporary file keeps its mode otherwise
    with os.fdopen(fd, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def load_identities(path: Path, ident: FaceIdentifier) -> FaceIdentifier:
    """Put the people stored at `path` into `ident` (same face space expected; checked)."""
    with np.load(Path(path), allow_pickle=False) as z:
        ev = z["eigenvalues"]
        if len(ev) < ident.n_dims or not np.allclose(ev[: ident.n_dims], ident.eigenvalues[: ident.n_dims], rtol=1e-4):
            raise ValueError(f"{path}: enrolled people belong to a different face space")
        for i, n in enumerate(json.loads(str(z["index"]))):
            ident.set_model(PersonModel(n, z[f"p{i}_weights"], z[f"p{i}_means"], z[f"p{i}_variances"]),
                            z[f"p{i}_samples"])
    return ident
