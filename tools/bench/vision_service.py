"""`anchorbot bench vision-service`: per-frame processing_ns of
the running vision service (JPEG decode, exposure check, face pipeline, percept assembly) over an
in-memory bus, at 189x139, 320x240 and 640x480 with 0 and 1 face, beside the JPEG decode alone
(the baseline measured in the same run)."""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from anchorbot.common import keys
from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import FacePercepts
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.vision.camera_source import decode_camera_image, encode_camera_image
from anchorbot.services.vision.service import VisionSettings, build_service
from anchorbot.tools.train.face_images import DATA_DIR

SIZES = ((189, 139), (320, 240), (640, 480))


def frames(w: int, h: int, with_face: bool, n: int) -> list[np.ndarray]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.vision_frames import ORL, background, orl_image, paste_face, synthetic_face
    out = []
    for k in range(n):
        img = background(w, h, k)
        if with_face:
            face = orl_image("s3", 1 + k % 10) if ORL.is_dir() else synthetic_face()
            paste_face(img, face, w // 2, int(h * 0.15), max(24, w // 5))
        out.append(img)
    return out


def measure(w: int, h: int, with_face: bool, n: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "v.toml"
        cfg.write_text(f'[robot]\nname = "bench"\n[runtime]\nsensor_queue_depth = 1000\n'
                       f'[vision]\nidentities_file = "{Path(tmp) / "p.npz"}"\n')
        settings = load_settings(VisionSettings, cfg, env={})
        bus = MemoryBus()
        got: list[FacePercepts] = []
        done = threading.Event()
        with MemoryTransport(bus) as peer, MemoryTransport(bus) as t:
            def on(k, p):
                got.append(decode(p, FacePercepts, k))
                if len(got) >= n:
                    done.set()
            peer.subscribe(keys.FACE_PERCEPTS.key("bench"), on)
            service = build_service(settings, t)
            th = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
            th.start()
            msgs = [encode_camera_image(f, i + 1, i) for i, f in enumerate(frames(w, h, with_face, n))]
            dec = []
            for msg in msgs:
                a = time.perf_counter()
                decode_camera_image(msg)
                dec.append(time.perf_counter() - a)
            for msg in msgs:
                peer.publish(keys.CAMERA_IMAGE.key("bench"), encode(msg))
                time.sleep(0.001)
            done.wait(60)
            service.stop()
            th.join(5)
    ms = np.array([g.processing_ns for g in got[2:]]) / 1e6   # the first frames lock the skin model
    return {"size": f"{w}x{h}", "faces": int(with_face), "frames": len(ms),
            "median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)),
            "jpeg_decode_ms": float(np.median(dec) * 1e3),
            "faces_found_per_frame": float(np.mean([len(g.percepts) for g in got[2:]]))}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="anchorbot bench vision-service", description=__doc__)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    for w, h in SIZES:
        for face in (False, True):
            print(f"bench vision_service: {w}x{h}, {int(face)} face", file=sys.stderr, flush=True)
            rows.append(measure(w, h, face, args.frames))
    if args.json:
        print(json.dumps({"rows": rows, "orl": str(DATA_DIR / "faces" / "orl")}, indent=2))
        return 0
    print(f"{'frame':>8} {'faces':>5} {'median ms':>10} {'p95 ms':>7} {'jpeg ms':>8} {'found':>6}")
    for r in rows:
        print(f"{r['size']:>8} {r['faces']:>5} {r['median_ms']:>10.2f} {r['p95_ms']:>7.2f} "
              f"{r['jpeg_decode_ms']:>8.2f} {r['faces_found_per_frame']:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
