"""CLEAR-MOT frame matching (Bernardin & Stiefelhagen 2008) as py-motmetrics does it, in a few
microseconds a frame instead of a few hundred: the same events in the same order, so
motmetrics' own metric code (MOTA, MOTP, IDF1, ...) computes the figures from them.

py-motmetrics' MOTAccumulator.update spends most of its time in numpy calls on the tiny
per-frame arrays of a laser tracker (2-6 objects); this subclass does the same steps on Python
lists and calls the same solver (scipy's linear_sum_assignment with motmetrics' expensive edges).
tests/test_eval_track_matching.py checks the events against motmetrics' on random sequences.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import motmetrics as mm
import numpy as np
from scipy.optimize import linear_sum_assignment

NAN = float("nan")


def _assign(dists: np.ndarray) -> list[tuple[int, int]]:
    """motmetrics.lap with the scipy solver: non-edges become one large cost, excluded after."""
    valid = np.isfinite(dists)
    if not valid.any():
        return []
    if valid.all():
        costs = dists
    else:
        c = np.abs(dists[valid]).max() + 1
        costs = np.where(valid, dists, 2 * min(dists.shape) * c + 1)
    rids, cids = linear_sum_assignment(costs)
    return [(int(i), int(j)) for i, j in zip(rids, cids) if valid[i, j]]


class FastMOTAccumulator(mm.MOTAccumulator):
    """mm.MOTAccumulator with a faster update() (auto frame ids or explicit ones, no `vf` log)."""

    def update(self, oids: Sequence, hids: Sequence, dists, frameid=None, vf: str = "") -> int:  # noqa: C901
        if vf != "":
            return super().update(oids, hids, dists, frameid, vf)
        self.dirty_events = True
        oids = list(oids)
        hids = list(hids)
        no, nh = len(oids), len(hids)
        d = np.asarray(dists, dtype=float).reshape(no, nh) if no * nh else np.zeros((no, nh))
        fi = self._indices["FrameId"]
        if frameid is None:
            assert self.auto_id, "auto-id is not enabled"
            frameid = fi[-1] + 1 if fi else 0
        else:
            assert not self.auto_id, "Cannot provide frame id when auto-id is enabled"
        ev_i = self._indices["Event"]
        t_, o_, h_, d_ = (self._events[k] for k in ("Type", "OId", "HId", "D"))
        eid = 0

        def emit(typ: str, o, h, dist) -> None:
            nonlocal eid
            fi.append(frameid)
            ev_i.append(eid)
            eid += 1
            t_.append(typ)
            o_.append(o)
            h_.append(h)
            d_.append(dist)

        emit("RAW", NAN, NAN, NAN)
        dl = d.tolist()
        used_o = [False] * no
        used_h = [False] * nh
        for i in range(no):  # row-major, as np.where(np.isfinite(dists))
            row = dl[i]
            for j in range(nh):
                v = row[j]
                if not math.isnan(v) and not math.isinf(v):
                    emit("RAW", oids[i], hids[j], v)
                    used_o[i] = used_h[j] = True
        # np.unique / setdiff1d order: sorted by position
        for i in range(no):
            if not used_o[i]:
                emit("RAW", oids[i], NAN, NAN)
        for j in range(nh):
            if not used_h[j]:
                emit("RAW", NAN, hids[j], NAN)

        o_mask = [False] * no
        h_mask = [False] * nh
        if no * nh > 0:
            # 1. carry forward established correspondences still within the gate
            for i in range(no):
                o = oids[i]
                if o not in self.m:
                    continue
                hprev = self.m[o]
                j = next((k for k in range(nh) if not h_mask[k] and hids[k] == hprev), None)
                if j is None:
                    continue
                v = dl[i][j]
                if math.isfinite(v):
                    o_mask[i] = h_mask[j] = True
                    self.m[o] = hids[j]
                    emit("MATCH", o, hids[j], v)
                    self.last_match[o] = frameid
                    self.hypHistory[hids[j]] = frameid
            # 2. the rest by minimum total distance
            free_rows = [i for i in range(no) if not o_mask[i]]
            free_cols = [j for j in range(nh) if not h_mask[j]]
            if free_rows and free_cols:
                dm = d.copy()
                dm[np.array(o_mask, dtype=bool), :] = np.nan
                dm[:, np.array(h_mask, dtype=bool)] = np.nan
                for i, j in _assign(dm):
                    o, h, v = oids[i], hids[j], float(dm[i, j])
                    is_switch = (o in self.m and self.m[o] != h
                                 and abs(frameid - self.last_occurrence[o]) <= self.max_switch_time)
                    if is_switch and h not in self.hypHistory:
                        emit("ASCEND", o, h, v)
                    if h in self.res_m and self.res_m[h] != o:
                        if o not in self.last_match:
                            emit("MIGRATE", o, h, v)
                        emit("TRANSFER", o, h, v)
                    self.hypHistory[h] = frameid
                    self.last_match[o] = frameid
                    emit("SWITCH" if is_switch else "MATCH", o, h, v)
                    o_mask[i] = h_mask[j] = True
                    self.m[o] = h
                    self.res_m[h] = o
        for i in range(no):
            if not o_mask[i]:
                emit("MISS", oids[i], NAN, NAN)
        for j in range(nh):
            if not h_mask[j]:
                emit("FP", NAN, hids[j], NAN)
        for o in oids:
            self.last_occurrence[o] = frameid
        return frameid
