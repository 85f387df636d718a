"""Cross-process delivery: a second Python process with its own Zenoh session talks to this one."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common.transport import ZenohTransport
from tests.net_support import free_port

pytestmark = pytest.mark.zenoh
ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import sys, threading, time
    from anchorbot.common.transport import ZenohTransport
    endpoint = sys.argv[1]
    acked = threading.Event()
    with ZenohTransport(mode="peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"],
                        multicast_scouting=False) as t:
        t.declare_liveliness("xproc/alive/child")
        t.subscribe("xproc/ack", lambda k, p: acked.set())
        i = 0
        deadline = time.monotonic() + 10
        while not acked.is_set() and time.monotonic() < deadline:
            t.publish(f"xproc/data/{i}", f"hello {i}".encode())
            i += 1
            acked.wait(0.05)
    sys.exit(0 if acked.is_set() else 3)
""")


def test_second_process_publishes_and_its_token_dies_with_it():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[tuple[str, bytes]] = []
    alive: list[tuple[str, bool]] = []
    first = threading.Event()
    gone = threading.Event()
    with ZenohTransport(mode="peer", listen=[endpoint], multicast_scouting=False) as t:
        def on_data(key: str, payload: bytes) -> None:
            got.append((key, payload))
            first.set()

        def on_alive(key: str, is_alive: bool) -> None:
            alive.append((key, is_alive))
            if not is_alive:
                gone.set()

        t.subscribe("xproc/data/*", on_data)
        t.subscribe_liveliness("xproc/alive/*", on_alive)
        child = subprocess.Popen([sys.executable, "-c", CHILD, endpoint], cwd=ROOT)
        try:
            assert first.wait(10), "no sample from the child process"
            for _ in range(20):  # the ack may race the child's subscription declaration
                t.publish("xproc/ack", b"ok")
                if child.poll() is not None:
                    break
                time.sleep(0.1)
            t0 = time.monotonic()
            assert child.wait(10) == 0
            exit_s = time.monotonic() - t0
            assert gone.wait(5), f"child's token not withdrawn: {alive}"
        finally:
            if child.poll() is None:
                child.kill()
    key, payload = got[0]
    assert key.startswith("xproc/data/") and payload == f"hello {key.rsplit('/', 1)[1]}".encode()
    assert ("xproc/alive/child", True) in alive and alive[-1] == ("xproc/alive/child", False)
    assert exit_s < 5, "a child with a closed session must exit promptly"
