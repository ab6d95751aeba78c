"""Ordered start-up: `cafe serve`'s children say when their start-up is over (`--ready-fd`)
and the control loop's first tick waits for them (`cafe.child_process`). Real child
processes and pipes; the service case runs `cafe serve --demo`'s own start-up in-process."""

from __future__ import annotations

import asyncio
import sys

import pytest

from cafe import child_process
from cafe.child_process import ChildProcess, wait_all_ready
from tests.service_helpers import loopback_config

# A child as the service starts it: `--ready-fd N` last on its command line.
SIGNALS = """
import os, sys, time
fd = int(sys.argv[sys.argv.index("--ready-fd") + 1])
os.write(fd, b"r"); os.close(fd)
time.sleep(600)
"""
NEVER = "import time; time.sleep(600)"
EXITS = "raise SystemExit(3)"


class Script(ChildProcess):
    name = "a test child"

    def __init__(self, code: str, stdin: bytes | None = None) -> None:
        super().__init__()
        self.spawn([sys.executable, "-c", code], stdin=stdin)


@pytest.fixture
def children():
    made: list[ChildProcess] = []

    def make(code: str, stdin: bytes | None = None) -> Script:
        made.append(Script(code, stdin))
        return made[-1]

    yield make
    for c in made:
        c.stop_blocking(timeout=5.0)


async def test_a_child_that_signals_is_ready_and_keeps_running(children):
    child = children(SIGNALS)
    assert await child.wait_ready() is True
    assert child.running()


async def test_a_child_that_exits_before_signalling_is_not_ready(children):
    child = children(EXITS)
    assert await child.wait_ready() is False
    assert child.proc.wait(timeout=30) == 3


# Exits 0 when its standard input was exactly 1 MB of b"c", then end of file.
READS_STDIN = """
import sys
raise SystemExit(0 if sys.stdin.buffer.read() == b"c" * 1_000_000 else 1)
"""


@pytest.mark.parametrize(
    ("code", "expected"),
    [
        # 1 MB: more than a pipe's buffer, so the write waits for the child to read it.
        pytest.param(READS_STDIN, 0, id="read-whole-then-eof"),
        # The write meets a closed pipe (EPIPE): not an error of spawn's.
        pytest.param(EXITS, 3, id="exits-without-reading"),
    ],
)
async def test_a_child_gets_its_stdin_through_a_pipe(children, code, expected):
    child = children(code, stdin=b"c" * 1_000_000)
    assert await child.wait_ready() is False  # these two never signal
    assert child.proc.wait(timeout=30) == expected


async def test_the_wait_names_the_children_still_starting_up(children):
    ready, slow = children(SIGNALS), children(NEVER)
    assert await ready.wait_ready()  # its byte is read: asking again only checks it runs
    assert await wait_all_ready([ready, slow], timeout=0.5) == [slow]
    assert await wait_all_ready([], timeout=0.5) == []
    assert slow._ready_r is None  # the pipe was closed when the wait gave up


async def test_a_stop_request_ends_the_wait(children):
    slow = children(NEVER)
    stop = asyncio.Event()
    asyncio.get_running_loop().call_later(0.1, stop.set)
    # No time limit of its own: only the stop can end it (the outer guard fails the test).
    waiting = wait_all_ready([slow], timeout=None, stop=stop)
    assert await asyncio.wait_for(waiting, 60.0) == [slow]


async def test_a_child_whose_service_stopped_listening_still_runs(children, tmp_path):
    """The wait gave up (closed its end) before the child signalled: the child's write
    fails quietly (`signal_ready` never raises) and it goes on."""
    marker = tmp_path / "signalled"
    late = children(
        "import sys, time; time.sleep(0.3)\n"
        "from cafe.child_process import signal_ready\n"
        'signal_ready(int(sys.argv[sys.argv.index("--ready-fd") + 1]))\n'
        f"open({str(marker)!r}, 'w').close()\n"
        "time.sleep(600)"
    )
    assert await wait_all_ready([late], timeout=0.05) == [late]
    for _ in range(600):  # until the child has written (into the closed pipe), ≤ 60 s
        if marker.exists() or not late.running():
            break
        await asyncio.sleep(0.1)
    assert marker.exists() and late.running()


async def test_cafe_serve_ticks_only_after_its_children_started_up(cfg, monkeypatch, capsys):
    """`cafe serve --demo` (no view: no OpenGL needed) in-process: when the wait for the
    demo operator returns, it was ready and the control loop had not ticked; then it ticks."""
    from cafe.service import app
    from cafe.service.service import Service

    seen: dict = {}
    real_startup, real_wait = Service.startup, child_process.wait_all_ready

    async def startup(self):
        seen["service"] = self
        await real_startup(self)

    async def wait(children, timeout, stop):
        seen["children"] = [c.name for c in children]
        seen["not_ready"] = await real_wait(children, timeout, stop)
        seen["ticks_then"] = seen["service"].control.stats.ticks
        return seen["not_ready"]

    monkeypatch.setattr(Service, "startup", startup)
    monkeypatch.setattr(child_process, "wait_all_ready", wait)
    code = await app._serve(loopback_config(cfg), demo=True, viewer=False, duration=0.5, view=False)
    assert code == 0
    assert seen["children"] == ["the demo operator"]
    assert seen["not_ready"] == []
    assert seen["ticks_then"] == 0
    assert seen["service"].control.stats.ticks > 0
    assert "did not finish starting up" not in capsys.readouterr().out
