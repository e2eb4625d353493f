"""The operator's console (Textual): ``fourphase run`` and ``fourphase io`` in a terminal.

It runs in its own process (``python -m gateway.console``), talking to the session over
:mod:`gateway.operator`'s socket: it draws the status snapshots it receives and sends
every key the operator presses.  It decides nothing itself: the session acts on the keys,
so an e-stop is one packet away from the wire, and a console that hangs or dies stops the
session safely.

Keys (both consoles): space = e-stop, a = arm, r = re-arm (after a reconnect or a latched
SAFE), q = quit (the safe stop).  ``run``: w = walk, s = stop (Stand, valves locked),
l = learning on/off.  ``io``: ←/→ choose the valve channel, +/- its duty, *hold* e to
extend or c to contract it (released, it returns to its safe mode).
"""

from __future__ import annotations

import os
import select
import time
from typing import Any, ClassVar

from rich.table import Table
from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import Footer, RichLog, Static

from gateway.operator import ConsoleEndpoint

__all__ = ["ConsoleApp", "IoConsole", "RunConsole", "console_app"]

STATE_STYLE = {"ARMED": "bold green", "STALE": "bold yellow", "CONFIGURED": "cyan",
               "SAFE": "bold red"}
FLAG_NAMES = ((0x01, "STALE"), (0x02, "LATCHED"), (0x04, "ESTOP"), (0x08, "WATCHDOG"),
              (0x10, "LATE"), (0x20, "APPLIED"))
DI_NAMES = ("tilt front 5", "tilt front 10", "tilt back 5", "tilt back 10", "tilt left 5",
            "tilt left 10", "tilt right 5", "tilt right 10", "foot LF", "foot RF", "foot LB",
            "foot RB")
CODE_STYLE = {1: "green", 2: "green", 3: "green", 4: "bright_green", 5: "white", 6: "yellow",
              7: "yellow", 8: "bold red"}


def _stroke(raw: int, cal: list[int] | None) -> str:
    """The calibrated stroke (0 % contracted, 100 % extended), from the robot file's pot
    calibration; outside the calibrated range it is shown with a mark."""
    if not cal or cal[0] == cal[1]:
        return "-"
    s = 100.0 * (raw - cal[0]) / (cal[1] - cal[0]) + 0.0  # (+ 0.0: no "-0.0")
    return f"{s:5.1f} %" + (" !" if s < -2 or s > 102 else "")


def terminal_gone(fd: int) -> bool:
    """True once the terminal on ``fd`` hung up (its window closed, the master of its pty
    gone): no key can come any more, the e-stop included."""
    poller = select.poll()
    poller.register(fd, 0)  # POLLHUP, POLLERR and POLLNVAL are always reported
    try:
        return bool(poller.poll(0))
    except OSError:
        return True


def _flags(v: int) -> str:
    return " ".join(name for bit, name in FLAG_NAMES if v & bit) or "-"


COMMON: list[BindingType] = [
    Binding("space", "key('space', 'estop')", "E-STOP", priority=True),
    Binding("a", "key('a', 'arm')", "arm"),
    Binding("r", "key('r', 'rearm')", "re-arm"),
    Binding("q", "key('q', 'quit')", "quit"),
]


class ConsoleApp(App[None]):
    """The common part; :class:`RunConsole` and :class:`IoConsole` add their keys."""

    BINDINGS: ClassVar[list[BindingType]] = COMMON
    MODE = "run"

    CSS = """
    #top { height: auto; }
    .panel { border: round $accent; padding: 0 1; height: auto; }
    #events { height: 8; border: round $secondary; }
    #banner { height: auto; padding: 0 1; }
    """
    def __init__(self, endpoint: ConsoleEndpoint) -> None:
        super().__init__()
        self.endpoint = endpoint
        self.mode = self.MODE
        self.status: dict[str, Any] = {}
        self.summary: dict[str, Any] | None = None
        self.channel = 0
        self.duty = 50
        self.sent: list[dict[str, Any]] = []  #: every key message sent (for tests)
        self._tty: int | None = None  #: the terminal the keys come from, watched for a hang-up

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield Static(id="banner")
        with Horizontal(id="top"):
            yield Static(id="device", classes="panel")
            yield Static(id="loop", classes="panel")
        with Vertical():
            yield Static(id="main", classes="panel")
            yield Static(id="extra", classes="panel")
        yield RichLog(id="events", max_lines=200, markup=False, wrap=True)
        yield Footer()

    def on_mount(self) -> None:
        self.title = f"fourphase {self.mode}"
        self._tty = 0 if not self.is_headless and os.isatty(0) else None
        self.set_interval(0.05, self._poll)
        self._render()

    # ------------------------------------------------------------------ keys
    def _send(self, key: str, action: str, **extra: Any) -> None:
        msg = {"type": "key", "key": key, "action": action, "t_ns": time.monotonic_ns(),
               **extra}
        self.sent.append(msg)
        self.endpoint.send(msg)

    def action_key(self, key: str, action: str) -> None:
        self._send(key, action)
        if action in ("estop", "quit"):
            self.query_one("#banner", Static).update(Text(
                "E-STOP sent" if action == "estop" else "stopping safely ...", style="bold red"))

    async def action_quit(self) -> None:
        """Textual's own quit (Ctrl-Q, the command palette) is the operator's quit: the
        session takes its safe stop and the console ends with it, not before it."""
        self.action_key("ctrl+q", "quit")

    def action_channel(self, step: int) -> None:
        self.channel = (self.channel + step) % 16
        self._send("left" if step < 0 else "right", "none", channel=self.channel)
        self._render()

    def action_duty(self, step: int) -> None:
        self.duty = max(10, min(100, self.duty + step))
        self._send("+" if step > 0 else "-", "none", duty=self.duty)
        self._render()

    def action_jog(self, mode: str) -> None:
        self._send("e" if mode == "EXTEND" else "c", "jog", channel=self.channel, mode=mode,
                   duty=self.duty)

    # ------------------------------------------------------------------ the session
    def _poll(self) -> None:
        if self._tty is not None and terminal_gone(self._tty):
            self.exit()  # the session sees its console go away and stops safely
            return
        changed = False
        for msg in self.endpoint.receive(0):
            kind = msg.get("type")
            if kind == "status":
                self.status = msg
                changed = True
            elif kind == "event":
                self.query_one("#events", RichLog).write(f"[{msg.get('level', 'info')}] "
                                                          f"{msg.get('text', '')}")
            elif kind == "end":
                self.summary = msg.get("summary") or {}
                self._show_end()
                self.set_timer(1.5, self.exit)
        if self.endpoint.gone and self.summary is None:
            self.summary = {}
            self._show_end()
            self.set_timer(1.0, self.exit)
        if changed:
            self._render()

    def _show_end(self) -> None:
        s = self.summary or {}
        text = Text(f"session ended: {s.get('stop_reason', 'the session went away')}"
                    f" (exit {s.get('exit_code', '?')}); safe stop: {s.get('safe_stop', '?')}",
                    style="bold")
        self.query_one("#banner", Static).update(text)

    def _render(self) -> None:
        st = self.status
        device = st.get("device", "-")
        banner = Text()
        banner.append(f" {device} ", style=STATE_STYLE.get(device, "white") + " reverse")
        banner.append(f"  link {st.get('link', '-')}  ")
        if st.get("held"):
            banner.append(f"HELD SAFE: {st['held']} (r = re-arm)  ", style="bold yellow")
        if self.mode == "run":
            banner.append("WALKING" if st.get("walking") else "STANDING (w = walk)",
                          style="bold green" if st.get("walking") else "white")
            if st.get("degrading"):
                banner.append("  DEGRADED: miss budget", style="bold yellow")
        if self.summary is None:
            self.query_one("#banner", Static).update(banner)
        dev = Table.grid(padding=(0, 1))
        dev.add_row("port", str(st.get("url", "-")))
        dev.add_row("state", Text(device, style=STATE_STYLE.get(device, "white")))
        dev.add_row("flags", _flags(int(st.get("flags", 0))))
        counters = st.get("device_counters") or {}
        dev.add_row("device", ", ".join(f"{k} {counters[k]}" for k in
                                        ("crc_errors", "framing_errors", "late_cmds",
                                         "wdt_trips", "rejected_cmds") if k in counters) or "-")
        link = st.get("link_counters") or {}
        dev.add_row("link", f"frames {link.get('frames', 0)}, dropped {link.get('dropped', 0)}, "
                            f"crc {link.get('crc_errors', 0)}, foreign {link.get('foreign', 0)}")
        self.query_one("#device", Static).update(dev)
        loop = Table.grid(padding=(0, 1))
        loop.add_row("rate", f"{st.get('rate_hz', 0):.0f} Hz")
        loop.add_row("answered", f"{st.get('answered', 0)} of {st.get('samples', 0)}")
        loop.add_row("skipped / late", f"{st.get('skipped', 0)} / {st.get('late', 0)}")
        loop.add_row("lost / degraded", f"{st.get('lost', 0)} / {st.get('degraded', 0)}")
        p99 = st.get("host_us_p99")
        loop.add_row("host p99", "-" if p99 is None else f"{p99:.0f} us")
        loop.add_row("segments", f"{st.get('segments', 1)} ({st.get('reconnects', 0)} reconnects)")
        self.query_one("#loop", Static).update(loop)
        if self.mode == "run":
            self._render_run(st)
        else:
            self._render_io(st)

    def _render_run(self, st: dict[str, Any]) -> None:
        legs = Table(title=f"PSS {st.get('pss', '----')}   WCI {st.get('wci_ms', '-')} ms",
                     expand=True)
        for col in ("leg", "behaviour", "phase", "code"):
            legs.add_column(col)
        for leg in st.get("legs", []):
            code = int(leg.get("code", 0))
            legs.add_row(leg["leg"], Text(leg.get("behaviour") or "-",
                                          style=CODE_STYLE.get(code, "white")),
                         str(leg.get("phase", "")), str(code))
        self.query_one("#main", Static).update(legs)
        learn = Text(f"learning {'ON' if st.get('learning') else 'off'}")
        q = st.get("q")
        if q:
            actions = st.get("actions_ms") or list(range(len(q[0])))
            table = Table(title=f"Q (step {st.get('learner_steps', 0)})", expand=True)
            table.add_column("state")
            for a in actions:
                table.add_column(f"{a}")
            for name, row in zip(("IW", "NIW"), q, strict=False):
                best = max(range(len(row)), key=row.__getitem__)
                table.add_row(name, *[Text(f"{v:+.2f}", style="bold" if i == best else "")
                                      for i, v in enumerate(row)])
            self.query_one("#extra", Static).update(table)
        else:
            self.query_one("#extra", Static).update(learn)

    def _render_io(self, st: dict[str, Any]) -> None:
        program = st.get("program") or {}
        names = program.get("names") or [f"valve {k}" for k in range(16)]
        channels = program.get("channels") or [{"name": n, "adc": k, "cal": None}
                                                for k, n in enumerate(names)]
        adc = st.get("adc") or [0] * 16
        applied = st.get("applied") or [[0, 0]] * 16
        pots = Table(expand=True)
        for col in ("ch", "cylinder", "A/D", "raw", "stroke", "applied"):
            pots.add_column(col)
        jog = program.get("jog")
        for k in range(16):
            mode, duty = applied[k]
            out = ("LOCK", "EXTEND", "CONTRACT")[mode] + (f" {duty}%" if mode else "")
            mark = ">" if k == self.channel else " "
            style = "bold reverse" if jog and jog.get("channel") == k else (
                "bold" if k == self.channel else "")
            ch = channels[k]
            raw = adc[ch["adc"]] if 0 <= ch["adc"] < len(adc) else 0
            stroke = _stroke(raw, ch.get("cal"))
            pots.add_row(f"{mark}{k}", ch["name"], str(ch["adc"]), str(raw), stroke,
                         Text(out, style=style))
        self.query_one("#main", Static).update(pots)
        di = int(st.get("di", 0))
        switches = Text()
        for bit, name in enumerate(DI_NAMES):
            switches.append(f" {name} ", style="reverse bold" if di >> bit & 1 else "dim")
        jog_text = (f"jog: {jog['mode']} {names[jog['channel']]} at {jog['duty']} %"
                    if jog else f"channel {self.channel} ({names[self.channel]}), duty "
                    f"{self.duty} %: hold e / c")
        self.query_one("#extra", Static).update(Text.assemble(switches, "\n", jog_text))


class RunConsole(ConsoleApp):
    """``fourphase run``: the walking robot."""

    MODE = "run"
    BINDINGS: ClassVar[list[BindingType]] = [
        *COMMON,
        Binding("w", "key('w', 'walk')", "walk"),
        Binding("s", "key('s', 'stand')", "stop (Stand)"),
        Binding("l", "key('l', 'learn')", "learning on/off"),
    ]


class IoConsole(ConsoleApp):
    """``fourphase io``: every sensor, one valve at a time."""

    MODE = "io"
    BINDINGS: ClassVar[list[BindingType]] = [
        *COMMON,
        Binding("left", "channel(-1)", "channel -"),
        Binding("right", "channel(1)", "channel +"),
        Binding("plus,equals_sign", "duty(10)", "duty +"),
        Binding("minus", "duty(-10)", "duty -"),
        Binding("e", "jog('EXTEND')", "hold: extend"),
        Binding("c", "jog('CONTRACT')", "hold: contract"),
    ]


def console_app(endpoint: ConsoleEndpoint, mode: str) -> ConsoleApp:
    """The console for ``mode`` (``"run"`` or ``"io"``)."""
    if mode == "run":
        return RunConsole(endpoint)
    if mode == "io":
        return IoConsole(endpoint)
    raise ValueError(f"mode must be 'run' or 'io', got {mode!r}")
