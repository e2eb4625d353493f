"""A session with a headless console attached, for the console tests."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from gateway.link import SerialLink
from gateway.loop_core import Stepper
from gateway.operator import ConsoleEndpoint, OperatorEndpoint, socket_pair
from gateway.run_config import Recorder, RunnerConfig, RunSummary
from gateway.runner import GatewayRunner
from hil.plant import Plant
from hil.virtual_device import VirtualDevice


class PtyBench:
    """The Python virtual device on a real pty, behind a stable symlink, restartable."""

    def __init__(self, plant: Plant, link: Path) -> None:
        self.plant = plant
        self.link = link
        self.device = VirtualDevice(plant)
        self.device.serve_pty(link=link)

    @property
    def url(self) -> str:
        return str(self.link)

    def restart(self) -> None:
        """Power-cycle: the pty goes away, a rebooted device comes back at the same path."""
        boot = self.device.core.boot_count
        self.device.close()
        time.sleep(0.3)
        self.device = VirtualDevice(self.plant, boot_count=boot + 1)
        self.device.serve_pty(link=self.link)

    def close(self) -> None:
        self.device.close()


class Session:
    """A runner in a thread with the session's end of an operator socket."""

    def __init__(self, url: str, program: Stepper, config: RunnerConfig,
                 recorder: Recorder | None = None) -> None:
        ours, theirs = socket_pair()
        self.console_end = ConsoleEndpoint(theirs)
        self.link = SerialLink.open(url)
        self.runner = GatewayRunner(self.link, program, recorder, config,
                                    operator=OperatorEndpoint(ours))
        self.summary: RunSummary | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        self.summary = self.runner.run()
        self.runner.close_log()
        assert self.runner.operator is not None
        self.runner.operator.send_final({"type": "end", "summary": self.summary.to_dict()})
        self.runner.link.close()

    def join(self, timeout: float = 10.0) -> RunSummary:
        self.thread.join(timeout)
        assert self.summary is not None, "the session ended"
        return self.summary


async def until(predicate: Callable[[], bool], timeout: float = 5.0, what: str = "") -> None:
    import asyncio

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what or predicate}")


@pytest.fixture
def pty_bench(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Callable[[Plant],
                                                                                   PtyBench]]:
    made: list[PtyBench] = []

    def make(plant: Plant) -> PtyBench:
        b = PtyBench(plant, tmp_path / "robot")
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


async def press(app: object, key: str) -> None:
    """Press ``key`` in a running Textual app the way its terminal driver would.

    (``Pilot.press`` also waits until this *process* is idle, up to two seconds a key; with
    a live session in the same process it never is, so a held key would look released.)
    """
    import asyncio

    from textual import events
    from textual.app import App

    assert isinstance(app, App)
    char = " " if key == "space" else key if len(key) == 1 else None
    app.post_message(events.Key(key, char))
    await asyncio.sleep(0.03)
