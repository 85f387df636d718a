"""The person anchor's signature list: signatures sorted by acquisition time, late ones inserted in
place with the fusion recomputed for every later entry, bounded by a time horizon (paper, section 4)."""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np

from anchorbot.services.anchoring.fusion_model import Flat2, fuse_gaussian, fuse_gaussian_2d, fuse_names, fuse_scalar
from anchorbot.services.anchoring.motion_model import NS_PER_S, MotionModel, RandomWalkModel

LEGS = "legs"
FACE = "face"


@dataclass(frozen=True)
class Signature:
    """What one component anchor contributes at its percept's acquisition time (odometry frame).

    Height and name come only from faces (paper, section 6.4)."""

    stamp_ns: int
    source: str  # LEGS | FACE
    key: int  # percept identity within its scan; orders equal stamps and detects duplicates
    position_m: tuple[float, float]
    position_cov_m2: tuple[tuple[float, float], tuple[float, float]]
    height_m: float | None = None
    height_var_m2: float | None = None
    names: tuple[tuple[str, float], ...] | None = None

    def order_key(self) -> tuple[int, str, int]:
        return (self.stamp_ns, self.source, self.key)


class PersonState:
    """The composite signature at one time: position Gaussian (model state), height, name.

    A 2-D random-walk state is held as plain floats (`flat`: x, y, cov xx, xy, yx, yy), the arrays
    `mean` and `cov` are built from it on first use: the supervisor's per-step maths runs on the
    floats (numpy calls on 2-vectors cost more than the arithmetic). Equality as before: stamp and
    height only; `same_as` compares every attribute."""

    __slots__ = ("stamp_ns", "_mean", "_cov", "height_m", "height_var_m2", "names", "flat")

    def __init__(self, stamp_ns: int, mean: np.ndarray | None = None, cov: np.ndarray | None = None,
                 height_m: float | None = None, height_var_m2: float | None = None,
                 names: dict[str, float] | None = None, flat: Flat2 | None = None) -> None:
        if flat is None and (mean is None or cov is None):
            raise ValueError("PersonState needs mean and cov, or flat")
        self.stamp_ns = stamp_ns
        self._mean = mean
        self._cov = cov
        self.height_m = height_m
        self.height_var_m2 = height_var_m2
        self.names = names
        self.flat = flat

    @property
    def mean(self) -> np.ndarray:
        if self._mean is None:
            self._mean = np.array(self.flat[:2])  # type: ignore[index]  # no mean: flat is set
        return self._mean

    @property
    def cov(self) -> np.ndarray:
        if self._cov is None:
            f = self.flat
            self._cov = np.array(((f[2], f[3]), (f[4], f[5])))  # type: ignore[index,arg-type]  # as mean
        return self._cov

    def position_flat(self) -> Flat2:
        """(x, y, cov xx, xy, yx, yy) of the position part, as floats."""
        if self.flat is not None:
            return self.flat
        (x, y), ((a, b), (c, d)) = self.mean[:2].tolist(), self.cov[:2, :2].tolist()
        return (x, y, a, b, c, d)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PersonState):
            return NotImplemented
        return (self.stamp_ns, self.height_m, self.height_var_m2) == (other.stamp_ns, other.height_m,
                                                                      other.height_var_m2)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (f"PersonState(stamp_ns={self.stamp_ns!r}, mean={self.mean!r}, cov={self.cov!r}, "
                f"height_m={self.height_m!r}, height_var_m2={self.height_var_m2!r}, names={self.names!r})")

    def position(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mean[:2], self.cov[:2, :2]

    def same_as(self, other: "PersonState") -> bool:
        """Exact equality of every attribute (used by the order-independence property test)."""
        return (self.stamp_ns == other.stamp_ns and np.array_equal(self.mean, other.mean)
                and np.array_equal(self.cov, other.cov) and self.height_m == other.height_m
                and self.height_var_m2 == other.height_var_m2 and self.names == other.names)


def _flat_model(model: MotionModel) -> TypeGuard[RandomWalkModel]:
    """The paper's 2-D random walk runs on plain floats; other models on numpy arrays."""
    return type(model) is RandomWalkModel and model.dim == 2


def fuse_signature(state: PersonState | None, sig: Signature, model: MotionModel,
                   name_floor: float) -> PersonState:
    """One step of the fusion model: predict the previous state to the signature's time with the
    motion model, then multiply the Gaussians (paper, section 6.4); initialise what is missing."""
    if _flat_model(model):
        (zx, zy), ((r00, r01), (r10, r11)) = sig.position_m, sig.position_cov_m2
        z = (float(zx), float(zy), float(r00), float(r01), float(r10), float(r11))
        if state is None:
            flat: Flat2 | None = z
            height, height_var, names = None, None, None
        else:
            q = model.q_m2_per_s * abs((sig.stamp_ns - state.stamp_ns) / NS_PER_S)
            mx, my, p00, p01, p10, p11 = state.position_flat()
            flat = fuse_gaussian_2d((mx, my, p00 + q, p01 + 0.0, p10 + 0.0, p11 + q), z)
            if flat is None:  # singular: the matrix form reports it
                m_, c_ = fuse_gaussian(np.array((mx, my)), np.array(((p00 + q, p01), (p10, p11 + q))),
                                       np.array(z[:2]), np.array(((r00, r01), (r10, r11)), dtype=float))
                flat = (*m_.tolist(), *c_.ravel().tolist())
            height, height_var, names = state.height_m, state.height_var_m2, state.names
        mean = cov = None
    else:
        flat = None
        z_a = np.asarray(sig.position_m, dtype=float)
        r_a = np.asarray(sig.position_cov_m2, dtype=float)
        if state is None:
            mean, cov = model.initial(z_a, r_a)
            height, height_var, names = None, None, None
        else:
            dt_s = (sig.stamp_ns - state.stamp_ns) / NS_PER_S
            mean, cov = model.predict(state.mean, state.cov, dt_s)
            mean, cov = fuse_gaussian(mean, cov, z_a, r_a, model.observation_matrix())
            height, height_var, names = state.height_m, state.height_var_m2, state.names
    if sig.height_m is not None and sig.height_var_m2 is not None:
        if height is None or height_var is None:
            height, height_var = float(sig.height_m), float(sig.height_var_m2)
        else:
            height, height_var = fuse_scalar(height, height_var, sig.height_m, sig.height_var_m2)
    if sig.names is not None:
        names = fuse_names(names, dict(sig.names), name_floor)
    return PersonState(sig.stamp_ns, mean, cov, height, height_var, names, flat)


class FusionList:
    """Signatures of one person sorted by acquisition time, with the fused state after each.

    Entries older than `horizon_ns` before the newest are folded into a base state and dropped
    (counted); an arrival older than that is rejected (counted); an exact duplicate is ignored."""

    def __init__(self, model: MotionModel | None = None, horizon_ns: int = 2 * NS_PER_S,
                 name_floor: float = 0.05) -> None:
        self.model = model if model is not None else RandomWalkModel()
        self.horizon_ns = int(horizon_ns)
        self.name_floor = name_floor
        self._keys: list[tuple[int, str, int]] = []
        self._entries: list[Signature] = []
        self._states: list[PersonState] = []
        self._base: PersonState | None = None
        self._base_key: tuple[int, str, int] | None = None
        self.dropped_count = 0
        self.rejected_count = 0
        self.duplicate_count = 0
        self.recomputed_count = 0
        self._flat = _flat_model(self.model)
        self._version = 0  # bumped by every change, for the state_at cache
        self._cached: tuple[int, int, PersonState | None] | None = None

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def entries(self) -> tuple[Signature, ...]:
        return tuple(self._entries)

    def insert(self, sig: Signature) -> bool:
        """Insert a signature at its place in time; recompute the fusion for it and every later
        entry (paper, section 4). Returns False when rejected (too old) or a duplicate."""
        key = sig.order_key()
        if self._entries and sig.stamp_ns < self._entries[-1].stamp_ns - self.horizon_ns:
            self.rejected_count += 1
            return False
        if self._base_key is not None and key <= self._base_key:
            self.rejected_count += 1
            return False
        i = bisect.bisect_left(self._keys, key)
        if i < len(self._keys) and self._keys[i] == key:
            self.duplicate_count += 1
            return False
        self._keys.insert(i, key)
        self._entries.insert(i, sig)
        self._states.insert(i, self._states[i - 1] if i > 0 else self._base)  # type: ignore[arg-type]  # placeholder
        self._recompute_from(i)
        self._prune()
        self._version += 1
        return True

    def _recompute_from(self, i: int) -> None:
        prev = self._states[i - 1] if i > 0 else self._base
        for j in range(i, len(self._entries)):
            prev = fuse_signature(prev, self._entries[j], self.model, self.name_floor)
            self._states[j] = prev
            self.recomputed_count += 1

    def _prune(self) -> None:
        newest = self._entries[-1].stamp_ns
        cut = 0
        while cut < len(self._entries) - 1 and self._entries[cut].stamp_ns < newest - self.horizon_ns:
            cut += 1
        if cut:
            self._base = self._states[cut - 1]
            self._base_key = self._keys[cut - 1]
            del self._keys[:cut], self._entries[:cut], self._states[:cut]
            self.dropped_count += cut

    def latest(self) -> PersonState | None:
        """The fused state after the newest signature (None before the first one)."""
        return self._states[-1] if self._states else self._base

    def state_at(self, stamp_ns: int) -> PersonState | None:
        """The state predicted to `stamp_ns` from the last signature at or before it (or from the
        earliest one if `stamp_ns` precedes them all); None if nothing was fused yet. The last
        answer is kept until the list changes (the supervisor asks again for the same time)."""
        cached = self._cached
        if cached is not None and cached[0] == stamp_ns and cached[1] == self._version:
            return cached[2]
        i = bisect.bisect_right(self._keys, (stamp_ns, "\U0010ffff", 2**63)) - 1
        base = self._states[i] if i >= 0 else (self._base if self._base is not None else
                                                (self._states[0] if self._states else None))
        if base is None:
            return None
        if self._flat:
            q = self.model.q_m2_per_s * abs((stamp_ns - base.stamp_ns) / NS_PER_S)  # type: ignore[union-attr]  # _flat
            mx, my, p00, p01, p10, p11 = base.position_flat()
            out = PersonState(stamp_ns, None, None, base.height_m, base.height_var_m2, base.names,
                              (mx, my, p00 + q, p01 + 0.0, p10 + 0.0, p11 + q))
        else:
            mean, cov = self.model.predict(base.mean, base.cov, (stamp_ns - base.stamp_ns) / NS_PER_S)
            out = PersonState(stamp_ns, mean, cov, base.height_m, base.height_var_m2, base.names)
        self._cached = (stamp_ns, self._version, out)
        return out

    def last_stamp_ns(self, source: str | None = None) -> int | None:
        for sig in reversed(self._entries):
            if source is None or sig.source == source:
                return sig.stamp_ns
        return None
