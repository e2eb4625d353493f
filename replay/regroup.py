"""Trace items taken apart into their states and put back together (for :mod:`replay.perturb`).

:func:`flatten` lists every state of a trace's batches with where it was; a perturbation
edits that list; :func:`rebuild` (with :func:`by_batch`) makes batches of it again, and
:func:`with_states` does the same for an edit that only replaced states, rebuilding only
the batches it touched.
"""

from __future__ import annotations

from firmware_proto.messages import State
from replay.trace import Batch, Item

__all__ = ["by_batch", "flatten", "rebuild", "with_states"]


def flatten(items: list[Item]) -> list[tuple[int, int, State]]:
    """(item index, position in batch, state) for every state."""
    return [(j, p, st) for j, it in enumerate(items) if isinstance(it, Batch)
            for p, st in enumerate(it.states)]


def rebuild(items: list[Item], states_of: dict[int, list[State]]) -> list[Item]:
    """``items`` with each batch made of ``states_of`` its index (left out if none)."""
    out: list[Item] = []
    for j, it in enumerate(items):
        if isinstance(it, Batch):
            sts = states_of.get(j, [])
            if sts:
                out.append(Batch(it.rx_ns, tuple(sts)))
        else:
            out.append(it)
    return out


def with_states(items: list[Item], flat: list[tuple[int, int, State]],
                states: list[State]) -> list[Item]:
    """``items`` with the states of ``flat`` replaced by ``states`` (as many, in order).

    The same as ``rebuild(items, by_batch(...))`` of them: only the batches where a
    state is another object are rebuilt, the others are kept as they are (the same
    states, by identity); an empty batch (which :func:`rebuild` would leave out) takes the
    general path.
    """
    if len(states) != len(flat) or any(isinstance(it, Batch) and not it.states
                                       for it in items):
        return rebuild(items, by_batch([(j, q, s) for (j, q, _), s
                                          in zip(flat, states, strict=True)]))
    out = list(items)
    done: set[int] = set()
    for i in [i for i, (f, st) in enumerate(zip(flat, states, strict=True)) if f[2] is not st]:
        j, q, _ = flat[i]
        if j in done:
            continue
        done.add(j)
        b = items[j]
        assert isinstance(b, Batch)
        out[j] = Batch(b.rx_ns, tuple(states[i - q:i - q + len(b.states)]))
    return out


def by_batch(flat: list[tuple[int, int, State]]) -> dict[int, list[State]]:
    """The states of ``flat`` grouped by the index of their item."""
    out: dict[int, list[State]] = {}
    for j, _, st in flat:
        out.setdefault(j, []).append(st)
    return out
