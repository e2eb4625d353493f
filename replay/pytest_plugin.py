"""A pytest plugin: ``pytest --fourphase-sessions DIR`` checks every property on your sessions.

Registered as the ``pytest11`` entry point ``fourphase``.  Without the option it does
nothing at all.  With it, every ``*.mcap`` file under ``DIR`` (repeatable) is collected as
one test per property (``session.mcap::property``), each running the same search as
``fourphase check`` (:func:`replay.check.check_trace`); a failure is reported with its
shrunk example and written as a session file (to ``--fourphase-out``, default the test's
temporary directory) that ``fourphase replay`` reproduces.  When no test paths are given
on the command line, only the sessions are collected.

A session file that cannot be used is read once: the first of its tests to run fails
saying why, and the others are skipped, naming that test.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

__all__ = ["PropertyItem", "SessionFile"]


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("fourphase", "fourphase: properties over recorded sessions")
    g.addoption("--fourphase-sessions", action="append", default=[], metavar="DIR",
                help="check every replay property on perturbations of the sessions in DIR")
    g.addoption("--fourphase-examples", type=int, default=50, metavar="N",
                help="perturbed examples per property and session (default 50)")
    g.addoption("--fourphase-seed", type=int, default=0, metavar="S",
                help="seed of the examples (default 0)")
    g.addoption("--fourphase-out", default=None, metavar="DIR",
                help="write shrunk failures here (default: the test's tmp directory)")
    g.addoption("--fourphase-system", default="fourphase", metavar="NAME",
                help="the system under test (default fourphase; the fault:* variants of "
                     "replay.faults show that a property can fail)")


def _dirs(config: pytest.Config) -> list[Path]:
    return [Path(d).resolve() for d in config.getoption("fourphase_sessions") or []]


def pytest_configure(config: pytest.Config) -> None:
    dirs = _dirs(config)
    if not dirs:
        return
    for d in dirs:
        if not d.exists():
            raise pytest.UsageError(f"--fourphase-sessions {d}: no such file or folder")
    if config.getoption("fourphase_examples") < 1:
        raise pytest.UsageError("--fourphase-examples must be at least 1")
    from replay.faults import system_named

    try:
        system_named(config.getoption("fourphase_system"))
    except KeyError as exc:
        raise pytest.UsageError(f"--fourphase-system: {exc.args[0]}") from None
    if config.args_source != pytest.Config.ArgsSource.ARGS:
        config.args[:] = [str(d) for d in dirs]  # only the sessions, not the test suite
    else:
        config.args.extend(str(d) for d in dirs if str(d) not in config.args)


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> pytest.Collector | None:
    dirs = _dirs(parent.config)
    if not dirs or file_path.suffix != ".mcap":
        return None
    fp = file_path.resolve()
    if any(fp == d or d in fp.parents for d in dirs):
        return SessionFile.from_parent(parent, path=file_path)
    return None


class SessionFile(pytest.File):
    """One session file: a test per property."""

    _trace: Any = None
    unusable: str | None = None  #: why the file cannot be used, once it was read
    reported_by: str | None = None  #: the test that reported it

    def collect(self) -> Iterator[pytest.Item]:
        from replay.properties import PROPERTIES

        for prop in PROPERTIES:
            yield PropertyItem.from_parent(self, name=prop.name)

    def trace(self) -> Any:
        """The session's trace, read once; ``None`` if the file cannot be used
        (:attr:`unusable` says why)."""
        if self._trace is None and self.unusable is None:
            import warnings

            from replay.check import session_trace
            from replay.exceptions import ReplayError

            try:
                self._trace, note = session_trace(self.path)
            except ReplayError as exc:
                self.unusable = str(exc)
            else:
                if note is not None:
                    warnings.warn(note, pytest.PytestWarning, stacklevel=1)
        return self._trace


class PropertyItem(pytest.Item):
    """One property over one session's perturbations."""

    def runtest(self) -> None:
        from replay.check import check_trace, write_failure
        from replay.exceptions import ReplayError
        from replay.faults import system_named
        from replay.properties import by_name

        parent = self.parent
        assert isinstance(parent, SessionFile)
        cfg = self.config
        seed = cfg.getoption("fourphase_seed")
        try:
            system = system_named(cfg.getoption("fourphase_system"))
        except KeyError as exc:
            raise pytest.UsageError(str(exc.args[0])) from None
        trace = parent.trace()
        if trace is None:
            if parent.reported_by is not None:
                pytest.skip(f"{parent.path.name} cannot be used (reported by "
                            f"{parent.path.name}::{parent.reported_by})")
            parent.reported_by = self.name
            raise SessionUnusable(f"{parent.unusable}\n  (none of its properties can be "
                                  "checked: its other tests are skipped)")
        try:
            (verdict,) = check_trace(trace, source=str(parent.path),
                                     properties=by_name([self.name]),
                                     examples=cfg.getoption("fourphase_examples"), seed=seed,
                                     system=system)
        except ReplayError as exc:
            raise SessionUnusable(str(exc)) from None
        if verdict.failure is not None:
            out = cfg.getoption("fourphase_out")
            folder = Path(out) if out else Path(cfg._tmp_path_factory.mktemp("fourphase"))  # type: ignore[attr-defined]
            folder.mkdir(parents=True, exist_ok=True)
            path = write_failure(verdict.failure,
                                 folder / f"{parent.path.stem}-{self.name}-seed{seed}.mcap",
                                 source=str(parent.path), seed=seed)
            raise PropertyFailed(f"{self.name} fails after {verdict.examples} examples: "
                                 f"{verdict.failure.message}\n  example: "
                                 f"{verdict.failure.example.describe()}\n  session: {path} "
                                 f"(fourphase replay {path})")

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None
                     ) -> str:
        if isinstance(excinfo.value, PropertyFailed | SessionUnusable):
            return str(excinfo.value)
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int, str]:
        return self.path, 0, f"{self.path.name}::{self.name}"


class PropertyFailed(AssertionError):
    """A property failed on a perturbation of the session."""


class SessionUnusable(Exception):
    """The session file cannot be used."""
