"""`anchorbot vision` / `python -m anchorbot.services.vision`: face percepts from camera frames."""
from __future__ import annotations

import sys

from anchorbot.common.service_main import run_service, service_parser
from anchorbot.services.vision.service import VisionSettings, build_service


def parser():
    p = service_parser(
        "anchorbot vision",
        "The vision service (pc2): adaptive skin-colour segmentation, eigenface face detection and "
        "face identification (paper 6.2) on the frames of the pan-tilt camera. Frames come from the "
        "bus (anchorbot/<robot>/sensor/camera/image: simulator, recording or a camera driver), a V4L2 "
        "camera or a video file (both then published on that key, as a driver would). Publishes "
        "anchorbot/<robot>/percept/faces (acquisition time, processing latency, pan/tilt at the image "
        "time) and, with [vision].debug_image, debug/vision/image. Enrols people on "
        "anchorbot/<robot>/op/enrol and keeps them in [vision].identities_file.")
    p.add_argument("--source", choices=["bus", "v4l2", "file"], help="default [vision].source")
    p.add_argument("--device", metavar="DEV", help="V4L2 device index or /dev/videoN (implies --source v4l2)")
    p.add_argument("--file", metavar="PATH", help="video file to play (implies --source file)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="file: frames per second (default: the file's own); v4l2: requested fps")
    p.add_argument("--loop", action="store_true", default=None, help="file: play again at the end")
    p.add_argument("--exit-when-done", action="store_true", help="file: stop the service after the last frame")
    return p


def _build(settings, transport, args):
    source = args.source or ("file" if args.file else "v4l2" if args.device else None)
    return build_service(settings, transport, source=source, device=args.device, path=args.file,
                         rate_hz=args.rate, loop=args.loop, exit_when_done=args.exit_when_done)


def main(argv: list[str] | None = None) -> int:
    p = parser()
    return run_service(p, VisionSettings, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
