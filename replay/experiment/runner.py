"""Where an experiment's runs run: this process, a local process pool, or a Dask cluster.

Every runner takes the same tasks and gives the same outcomes (a run is a pure function of
its task: :func:`~replay.experiment.tasks.execute`), so no figure depends on where a run ran;
the report records each run's digest to show it.  Runs are handed out longest first (the
learning runs), and a ``follow_up`` callback may add tasks as others finish (the next step
of a bisection), so that the workers are never idle while a search waits on one run.

* :class:`SerialRunner` - in this process (``--workers 1``; the tests).
* :class:`PoolRunner` - a local :class:`~concurrent.futures.ProcessPoolExecutor`.
* :class:`DaskRunner` - ``distributed.Client(address)`` (``--dask ADDRESS``): a scheduler
  on this machine or another; its workers need fourphase installed at the same revision,
  which a canary run checks before anything else is handed out.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from replay.exceptions import ExperimentError
from replay.experiment.store import RunStore
from replay.experiment.tasks import Outcome, Task, execute

__all__ = [
    "DaskRunner",
    "FollowUp",
    "PoolRunner",
    "Runner",
    "SerialRunner",
    "make_runner",
    "parse_dask_address",
]

#: called with each finished outcome; returns the tasks it makes necessary (may be none)
FollowUp = Callable[[Outcome], Sequence[Task]]

_ADDRESS = re.compile(r"^(?:(tcp|tls|inproc|ws|wss)://)?([A-Za-z0-9_.\-\[\]:]+?):(\d{1,5})$")
_CANARY = Task("canary", "flat", 1, 4)


def parse_dask_address(address: str) -> str:
    """``host:port`` or ``tcp://host:port`` (tls, ws, wss too) -> the scheduler's address.

    Raises
    ------
    ExperimentError
        Not of that form, or the port is out of range.
    """
    m = _ADDRESS.match(address.strip())
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ExperimentError(
            f"--dask {address!r}: expected a scheduler address such as tcp://127.0.0.1:8786 "
            "or 127.0.0.1:8786"
        )
    return f"{m.group(1) or 'tcp'}://{m.group(2)}:{m.group(3)}"


def _connect(addr: str, timeout_s: float) -> None:
    """Open (and close) a TCP connection to ``addr``'s host and port, within ``timeout_s``.

    ``distributed`` retries a refused connection until its timeout: a scheduler that is not
    running (nothing listens on the port, the host says so at once) would cost the whole
    timeout.  A refusal is reported at once; an address that does not answer still waits
    ``timeout_s``.  Other failures (a name that does not resolve, no route) are left to the
    handshake, as before.  ``inproc://`` is not TCP: nothing to try.

    Raises
    ------
    ExperimentError
        The connection was refused, or nothing answered within ``timeout_s``.
    """
    scheme, _, rest = addr.partition("://")
    if scheme == "inproc":
        return
    host, _, port = rest.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except ConnectionRefusedError:
        raise ExperimentError(
            f"cannot reach the Dask scheduler at {addr}: the connection was refused (no "
            "scheduler listens there: is it running, on that port?)"
        ) from None
    except TimeoutError:
        raise ExperimentError(
            f"cannot reach the Dask scheduler at {addr} within {timeout_s:g} s: no answer to "
            "the connection"
        ) from None
    except OSError:
        pass


def _handshake(addr: str, timeout_s: float) -> None:
    """Exchange Dask's handshake with ``addr``, the answer included, within ``timeout_s``.

    ``distributed.Client`` bounds only the TCP connect: a port that accepts and never
    answers (a firewall, a stray service) hangs it for good, and one that answers in another
    protocol fails it with whatever its bytes decode to, then stalls the exit closing it.

    Raises
    ------
    ExperimentError
        No answer within ``timeout_s``, or an answer that is not Dask's.
    """
    import asyncio

    import distributed.comm
    import distributed.security

    dist: Any = distributed  # (its API is untyped)
    args = dist.security.Security().get_connection_args("client")

    async def probe() -> None:
        comm = await asyncio.wait_for(dist.comm.connect(addr, timeout=timeout_s, **args),
                                      timeout_s)
        await comm.close()

    try:
        asyncio.run(probe())
    except (OSError, TimeoutError) as exc:
        why = str(exc) or "the port accepts connections but does not answer as a scheduler"
        raise ExperimentError(
            f"cannot reach the Dask scheduler at {addr} within {timeout_s:g} s: {why}"
        ) from None
    except Exception as exc:  # its bytes decoded as Dask's: anything can come out
        raise ExperimentError(
            f"cannot reach the Dask scheduler at {addr}: what answers there is not a Dask "
            f"scheduler ({type(exc).__name__})"
        ) from None


def _cost(task: Task) -> float:
    return task.cycles * (4.0 if task.learn else 1.0)


def _progress(total: int, enabled: bool | None, desc: str) -> Any:
    from tqdm import tqdm

    # tqdm's disable: True hides, False shows, None shows on a terminal only
    disable = None if enabled is None else not enabled
    return tqdm(total=total, unit="run", desc=desc, disable=disable, file=sys.stderr,
                dynamic_ncols=True)


class Runner(ABC):
    """Runs tasks and their follow-ups; subclasses say where."""

    name = "runner"
    workers = 1

    def run(
        self,
        tasks: Iterable[Task],
        follow_up: FollowUp | None = None,
        *,
        progress: bool | None = None,
        desc: str = "runs",
        store: RunStore | None = None,
    ) -> list[Outcome]:
        """Every outcome, in the order the runs finished (sort them to report them).

        ``progress`` True / False shows / hides the bar; None shows it on a terminal.
        With a ``store``, a task it holds is not run again (its follow-ups are asked for
        as if it had just finished) and every run is kept in it the moment it finishes.
        """
        todo = sorted(tasks, key=_cost, reverse=True)
        done: list[Outcome] = []
        bar = _progress(len(todo), progress, desc)
        try:
            if store is not None:
                todo = _reuse(todo, store, follow_up, bar, done)
                follow_up = _reusing(follow_up, store, bar, done)
            for outcome in self._stream(todo, follow_up, bar):
                if store is not None:
                    store.put(outcome)
                done.append(outcome)
        finally:
            bar.close()
        return done

    @abstractmethod
    def _stream(
        self, todo: list[Task], follow_up: FollowUp | None, bar: Any
    ) -> Iterable[Outcome]:
        """Run ``todo`` (and the follow-ups each outcome asks for), yielding each outcome as
        it completes and advancing ``bar``: where the runs run is the subclass's concern."""

    def close(self) -> None:  # noqa: B027 (a runner without workers has none to release)
        """Release the workers."""

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _reuse(todo: list[Task], store: RunStore, follow_up: FollowUp | None, bar: Any,
           done: list[Outcome]) -> list[Task]:
    """The tasks of ``todo`` (and their follow-ups) ``store`` does not hold; the outcomes it
    holds go to ``done``.  A search's next probe depends only on its own earlier probes,
    so asking for follow-ups in this order gives the probes an uninterrupted run gives."""
    queue, left = list(todo), []
    while queue:
        task = queue.pop(0)
        outcome = store.get(task)
        if outcome is None:
            left.append(task)
            continue
        done.append(outcome)
        queue.extend(_more(follow_up, outcome, bar))
    return sorted(left, key=_cost, reverse=True)


def _reusing(follow_up: FollowUp | None, store: RunStore, bar: Any,
             done: list[Outcome]) -> FollowUp:
    """``follow_up``, with the follow-ups ``store`` holds taken from it (not run again)."""
    def follow(outcome: Outcome) -> Sequence[Task]:
        asked = list(follow_up(outcome)) if follow_up is not None else []
        bar.total += len(asked)
        left = _reuse(asked, store, follow_up, bar, done)
        bar.total -= len(left)  # (the caller counts the ones left to run)
        return left
    return follow


def _more(follow_up: FollowUp | None, outcome: Outcome, bar: Any) -> list[Task]:
    new = list(follow_up(outcome)) if follow_up is not None else []
    if new:
        bar.total += len(new)
        bar.refresh()
    bar.update(1)
    return new


class SerialRunner(Runner):
    """In this process, one run after another."""

    name = "this process"

    def _stream(
        self, todo: list[Task], follow_up: FollowUp | None, bar: Any
    ) -> Iterable[Outcome]:
        queue = list(todo)
        while queue:
            outcome = execute(queue.pop(0))
            queue.extend(_more(follow_up, outcome, bar))
            yield outcome


class PoolRunner(Runner):
    """A local pool of ``workers`` processes."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ExperimentError(f"--workers must be at least 1, got {workers}")
        self.workers = workers
        self.name = f"a local pool of {workers} processes"
        self._pool = ProcessPoolExecutor(max_workers=workers)

    def _stream(
        self, todo: list[Task], follow_up: FollowUp | None, bar: Any
    ) -> Iterable[Outcome]:
        pending: set[Future[Outcome]] = {self._pool.submit(execute, t) for t in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                try:
                    outcome = fut.result()
                except Exception as exc:  # a run failed in a worker: say which
                    raise ExperimentError(f"a run failed in a worker: {exc!r}") from exc
                for t in _more(follow_up, outcome, bar):
                    pending.add(self._pool.submit(execute, t))
                yield outcome

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskRunner(Runner):
    """The workers of a Dask distributed scheduler at ``address``."""

    def __init__(self, address: str, *, timeout_s: float = 10.0) -> None:
        addr = parse_dask_address(address)
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - a dependency of the package
            raise ExperimentError("--dask needs the 'distributed' package") from exc
        self._dist: Any = distributed  # (its API is untyped)
        _connect(addr, timeout_s)
        _handshake(addr, timeout_s)
        try:
            self._client: Any = self._dist.Client(addr, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ExperimentError(
                f"cannot reach the Dask scheduler at {addr} within {timeout_s:g} s: {exc}"
            ) from None
        info = self._client.scheduler_info()
        self.workers = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())
        self.name = f"the Dask scheduler at {addr} ({len(info.get('workers', {}))} workers)"
        self._addr = addr
        if self.workers < 1:
            self.close()
            raise ExperimentError(f"the Dask scheduler at {addr} has no workers")
        here = execute(_CANARY).digest
        try:
            there = self._client.submit(execute, _CANARY, pure=False).result(timeout=60)
        except Exception as exc:
            self.close()
            raise ExperimentError(f"a canary run failed on the Dask workers: {exc!r}") from None
        if there.digest != here:
            self.close()
            raise ExperimentError(
                f"the Dask workers at {addr} walk differently from this machine (another "
                "fourphase revision?): their figures would not be this tree's"
            )

    def _stream(
        self, todo: list[Task], follow_up: FollowUp | None, bar: Any
    ) -> Iterable[Outcome]:
        submit = self._client.submit
        futures = self._dist.as_completed([submit(execute, t, pure=False) for t in todo],
                                          loop=self._client.loop)
        for finished, fut in enumerate(futures):
            try:
                outcome = fut.result()
            except Exception as exc:
                if getattr(exc, "reason", None) == "scheduler-connection-lost":
                    raise ExperimentError(
                        f"lost the Dask scheduler at {self._addr} after {finished} of the "
                        "runs (it stopped, or the network to it failed)"
                    ) from None
                raise ExperimentError(f"a run failed on a Dask worker: {exc!r}") from exc
            for t in _more(follow_up, outcome, bar):
                futures.add(self._client.submit(execute, t, pure=False))
            yield outcome

    def close(self) -> None:
        # with the scheduler gone the client is still reconnecting; closing it cancels that,
        # which distributed logs as an error with its traceback (the loss is reported already)
        log = logging.getLogger("distributed.client")
        level = log.level
        if self._client.status == "connecting":
            log.setLevel(logging.CRITICAL)
        try:
            self._client.close()
        finally:
            log.setLevel(level)


def make_runner(workers: int | None = None, dask: str | None = None) -> Runner:
    """The runner the options ask for: Dask if ``dask``, else a pool of ``workers`` (default:
    the machine's cores), else (1 worker) this process."""
    if dask is not None:
        if workers is not None:
            raise ExperimentError("give --workers or --dask, not both")
        return DaskRunner(dask)
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ExperimentError(f"--workers must be at least 1, got {n}")
    return SerialRunner() if n == 1 else PoolRunner(n)
