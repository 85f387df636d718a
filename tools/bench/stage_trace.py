"""Stamps of every step a message takes through a service process (`bench latency --trace`, issue 15).

`python -m anchorbot.tools.bench.stage_trace OUT.json MODULE ARGS...` runs `python -m MODULE ARGS...`
with the transport's receive and put, the runtime's queueing, decode, handler and encode, the leg
detector and the anchoring step wrapped to record (CLOCK_MONOTONIC ns, label, key, thread) in a
list, written to OUT.json at exit. Every process of the bench shares the kernel's monotonic clock
(network namespaces do not change it), so the stamps of the source, base, anchoring and the probe
line up: `breakdown` cuts the laser path of each scan into its hops, hand-overs and stages.
Nothing of it is imported by the services themselves; without --trace they run untouched.
"""
from __future__ import annotations

import atexit
import functools
import json
import runpy
import statistics
import sys
import threading
import time
from typing import Any, Callable, Iterable, Sequence

MAX_EVENTS = 400_000  # about 40 MB of tuples at most; a bench run records some 20,000

_events: list[tuple[int, str, str, int]] = []


def mark(label: str, key: str = "") -> None:
    """Record now (monotonic ns) with a label, the key it concerns and the calling thread."""
    if len(_events) < MAX_EVENTS:
        _events.append((time.monotonic_ns(), label, key, threading.get_ident()))


def events() -> list[tuple[int, str, str, int]]:
    return list(_events)


def _around(owner: Any, name: str, before: str, after: str, key_of: Callable[..., str]) -> None:
    """Replace owner.name by a wrapper marking `before` and `after` around the call."""
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def wrapper(*args, **kwargs):
        key = key_of(*args, **kwargs)
        mark(before, key)
        try:
            return inner(*args, **kwargs)
        finally:
            mark(after, key)
    setattr(owner, name, wrapper)


def install() -> None:
    """Wrap the steps of the laser path in this process (transport, runtime, detector, anchoring)."""
    from anchorbot.common import runtime, transport

    dispatch = transport.Subscription._dispatch

    def traced_dispatch(self, *args):  # a transport thread got a sample (or token, or query)
        mark("rx", args[0] if args and isinstance(args[0], str) else "")
        return dispatch(self, *args)
    transport.Subscription._dispatch = traced_dispatch
    _around(transport.ZenohTransport, "publish", "put>", "put<", lambda self, key, payload: key)
    _around(runtime.Service, "_on_payload", "queue>", "queue<", lambda self, inbox, payload: inbox.key)
    _around(runtime.Service, "_process", "handle>", "handle<", lambda self, inbox, payload: inbox.key)
    _around(runtime, "decode", "decode>", "decode<", lambda payload, cls, key="?": key)
    _around(runtime, "encode", "encode>", "encode<", lambda msg: msg.kind)
    try:
        from anchorbot.services.base.leg_detection import LegDetector
        _around(LegDetector, "detect", "detect>", "detect<", lambda *a, **k: "")
    except ImportError:
        pass
    try:
        from anchorbot.services.anchoring import message_mapping as mm
        from anchorbot.services.anchoring.anchoring_core import AnchoringCore
        _around(AnchoringCore, "step", "step>", "step<", lambda *a, **k: "")
        _around(mm, "anchors_message", "anchors>", "anchors<", lambda *a, **k: "")
        _around(mm, "interest_message", "interest>", "interest<", lambda *a, **k: "")
    except ImportError:
        pass


def dump_at_exit(path: str, role: str) -> None:
    def dump() -> None:
        with open(path, "w") as f:
            json.dump({"role": role, "events": _events}, f)
    atexit.register(dump)


# ---------------------------------------------------------------- the breakdown

#: The laser path, point by point: (name of the step that ends here, role, label, key part).
#: The key part picks the message (a key containing it; "" any); the first such event after the
#: previous point counts, or after the sender's put> for the first point of a process (a receiver
#: may get the message before the sender's put has returned). A put's return ("put<") is timed
#: aside: on a loaded machine the woken receiver often preempts the sender inside its put, so the
#: chain goes on from the put's start (put + hop = the receiver's callback after put>).
LASER_PATH: tuple[tuple[str, str, str, str], ...] = (
    ("acquired", "source", "acquire", ""),
    ("source: LaserScan built + encoded", "source", "put>", "laser/scan"),
    ("  (aside: source's put returns)", "source", "put<", "laser/scan"),
    ("put + hop: scan -> base callback", "base", "rx", "laser/scan"),
    ("base: to the queue", "base", "queue>", "laser/scan"),
    ("base: queue -> handler", "base", "handle>", "laser/scan"),
    ("base: decode LaserScan", "base", "decode<", "laser/scan"),
    ("base: detect legs", "base", "detect<", ""),
    ("base: LegPercepts message", "base", "encode>", "leg_percepts"),
    ("base: encode LegPercepts", "base", "encode<", "leg_percepts"),
    ("base: to the put", "base", "put>", "percept/legs"),
    ("  (aside: base's put returns)", "base", "put<", "percept/legs"),
    ("put + hop: legs -> anchoring callback", "anchoring", "rx", "percept/legs"),
    ("anchoring: to the queue", "anchoring", "queue>", "percept/legs"),
    ("anchoring: queue -> handler", "anchoring", "handle>", "percept/legs"),
    ("anchoring: decode LegPercepts", "anchoring", "decode<", "percept/legs"),
    ("anchoring: admit + legs to the core", "anchoring", "step>", ""),
    ("anchoring: core step", "anchoring", "step<", ""),
    ("anchoring: before the anchors message", "anchoring", "anchors>", ""),
    ("anchoring: PersonAnchors message", "anchoring", "anchors<", ""),
    ("anchoring: encode PersonAnchors", "anchoring", "encode<", "person_anchors"),
    ("anchoring: to the put", "anchoring", "put>", "anchor/persons"),
    ("  (aside: anchoring's put returns)", "anchoring", "put<", "anchor/persons"),
    ("put + hop: anchors -> probe callback (pc2)", "probe", "rx", "anchor/persons"),
)


def _first_after(evs: Sequence[tuple[int, str, str, int]], times: list[int], t0: int, t1: int,
                 label: str, key: str) -> tuple[int, int] | None:
    import bisect
    i = bisect.bisect_left(times, t0)
    while i < len(evs) and evs[i][0] < t1:
        t, lab, k, th = evs[i]
        if lab == label and key in k:
            return t, th
        i += 1
    return None


def breakdown(traces: dict[str, list], acquisitions: Iterable[int], window_ns: int = 100_000_000,
              path: Sequence[tuple[str, str, str, str]] = LASER_PATH) -> dict[str, Any]:
    """Per step of `path`, the median and p90 us from the previous point (a put's return: from its
    start, aside) over the scans acquired at `acquisitions` (monotonic ns), each scan's events taken
    in [acquisition, next one or window); the points are taken in order (each after the previous
    one). Also how often base and anchoring handled the message on the thread that received it
    (inline) and the end-to-end median."""
    by_role = {r: sorted(tuple(e) for e in evs) for r, evs in traces.items()}
    times = {r: [e[0] for e in evs] for r, evs in by_role.items()}
    acq = sorted(acquisitions)
    steps: dict[str, list[float]] = {name: [] for name, *_ in path[1:]}
    totals: list[float] = []
    inline = {"base": [0, 0], "anchoring": [0, 0]}
    for n, a in enumerate(acq):
        end = min(acq[n + 1] if n + 1 < len(acq) else a + window_ns, a + window_ns)
        prev, t_prev, t_put, prev_role, points = a, a, a, path[0][1], {}
        for name, role, label, key in path[1:]:
            if role not in by_role:
                prev = None
                break
            since = t_prev if role == prev_role else t_put
            hit = _first_after(by_role[role], times[role], since, end, label, key)
            if hit is None:
                prev = None
                break
            t, th = hit
            steps[name].append((t - prev) / 1e3)
            points[(role, label)] = th
            if label == "put<":  # aside: the chain goes on from the put's start
                continue
            prev = t_prev = t
            prev_role = role
            if label == "put>":
                t_put = t
        if prev is not None:
            totals.append((prev - a) / 1e3)
        for role, (rx_label, handle_label) in (("base", ("rx", "handle>")), ("anchoring", ("rx", "handle>"))):
            if (role, rx_label) in points and (role, handle_label) in points:
                inline[role][1] += 1
                inline[role][0] += points[(role, rx_label)] == points[(role, handle_label)]

    def q(xs: list[float], p: float) -> float | None:
        if not xs:
            return None
        xs = sorted(xs)
        return round(xs[min(len(xs) - 1, int(round(p * (len(xs) - 1))))], 1)
    return {"steps_us": {k: {"p50": q(v, 0.5), "p90": q(v, 0.9), "n": len(v)} for k, v in steps.items()},
            "total_p50_us": q(totals, 0.5), "total_p90_us": q(totals, 0.9), "scans": len(totals),
            "sum_of_p50s_us": round(sum(statistics.median(v) for k, v in steps.items() if v and "aside" not in k), 1),
            "inline_fraction": {r: round(a / b, 3) if b else None for r, (a, b) in inline.items()}}


def breakdown_table(b: dict[str, Any], label: str = "") -> str:
    lines = [f"  laser path of {b['scans']} scans{' at ' + label if label else ''}, step by step (us from the previous point; CLOCK_MONOTONIC "
             f"of every process): end to end p50 {b['total_p50_us']} / p90 {b['total_p90_us']} us"]
    for name, v in b["steps_us"].items():
        lines.append(f"    {name:<46}{v['p50'] if v['p50'] is not None else '-':>9}{v['p90'] if v['p90'] is not None else '-':>9}")
    lines.append(f"    (sum of the p50s {b['sum_of_p50s_us']} us; handled on the receiving thread: "
                 + ", ".join(f"{r} {f:.0%}" if f is not None else f"{r} -" for r, f in b["inline_fraction"].items())
                 + ")")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m anchorbot.tools.bench.stage_trace OUT.json MODULE [ARGS...]", file=sys.stderr)
        return 2
    out, module, *rest = argv
    install()
    dump_at_exit(out, module.rsplit(".", 1)[-1])
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
