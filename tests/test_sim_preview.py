"""tools/ops/sim_preview.py writes a PNG of the room, people, route, scan and a camera frame."""
from anchorbot.tools.ops import sim_preview


def test_preview_writes_a_png(tmp_path):
    out = tmp_path / "sim.png"
    assert sim_preview.main(["--setup", "2", "--seed", "1", "--png", str(out), "--dt", "0.1"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
