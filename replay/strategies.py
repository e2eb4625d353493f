"""Hypothesis strategies that derive perturbed traces from a recorded one.

``perturbed(base)`` draws a :class:`~replay.perturb.Perturbed` example: a window of the
recorded trace and up to ``max_ops`` perturbations (:data:`replay.perturb.PERTURBATIONS`),
composed in the order drawn.  Every field shrinks toward the value that changes least —
an empty list of perturbations is the recorded trace itself, spans and amplitudes shrink
toward one sample and one count — and the window shrinks toward ``min_len`` batches from
the start, so a failing example ends as a short trace close to the recording.

``perturbed_traces(base)`` maps that to the :class:`~replay.trace.Trace` itself, for
``@given`` tests.
"""

from __future__ import annotations

from hypothesis import strategies as st

from replay import perturb as p
from replay.trace import Trace

__all__ = ["perturbation", "perturbed", "perturbed_traces"]

_IDX = st.integers(0, 1 << 16)
_SPAN = st.integers(1, 400)


def perturbation(*, kinds: tuple[type[p.Perturbation], ...] = p.PERTURBATIONS
                 ) -> st.SearchStrategy[p.Perturbation]:
    """One perturbation of one of ``kinds`` (all by default)."""
    table: dict[type[p.Perturbation], st.SearchStrategy[p.Perturbation]] = {
        p.AdcNoise: st.builds(p.AdcNoise, _IDX, _SPAN, st.integers(0, 15),
                              st.integers(1, 200), st.integers(0, 1 << 16)),
        p.AdcStuck: st.builds(p.AdcStuck, _IDX, _SPAN, st.integers(0, 15)),
        p.AdcSaturated: st.builds(p.AdcSaturated, _IDX, _SPAN, st.integers(0, 15),
                                  st.booleans()),
        p.TiltChatter: st.builds(p.TiltChatter, _IDX, _SPAN, st.integers(0, 7)),
        p.StuckSwitch: st.builds(p.StuckSwitch, _IDX, _SPAN, st.integers(0, 7), st.booleans()),
        p.FootContact: st.builds(p.FootContact, _IDX, _SPAN, st.integers(0, 3), st.booleans()),
        p.DeviceLate: st.builds(p.DeviceLate, _IDX, st.integers(1, 60)),
        p.DeviceStale: st.builds(p.DeviceStale, _IDX, st.integers(1, 60)),
        p.DeviceSafe: st.builds(p.DeviceSafe, _IDX, _SPAN, st.booleans(), st.booleans()),
        p.DropStates: st.builds(p.DropStates, _IDX, st.integers(1, 30)),
        p.DuplicateState: st.builds(p.DuplicateState, _IDX),
        p.ReorderStates: st.builds(p.ReorderStates, _IDX),
        p.LateStates: st.builds(p.LateStates, _IDX, st.integers(1, 30)),
        p.SeqJump: st.builds(p.SeqJump, _IDX, st.integers(1, (1 << 31) - 2)),
        p.LinkLoss: st.builds(p.LinkLoss, _IDX, st.integers(1, 1500)),
    }
    # the kind is drawn first and uniformly (``one_of`` would favour some kinds heavily)
    return st.sampled_from(kinds).flatmap(lambda k: table[k])


def perturbed(base: Trace, *, max_ops: int = 4, min_len: int = 20, max_len: int | None = None,
              kinds: tuple[type[p.Perturbation], ...] = p.PERTURBATIONS,
              focus: tuple[type[p.Perturbation], ...] = ()) -> st.SearchStrategy[p.Perturbed]:
    """A window of ``base`` (``min_len`` .. ``max_len`` batches) with perturbations.

    With ``focus``, up to half of the ``max_ops`` perturbations are drawn from those kinds
    (the ones that exercise a property's rule) and the rest from ``kinds``: Hypothesis
    does not draw the kinds evenly, and a rare kind would otherwise go untried for long.
    """
    n = max(1, len(base.batches))
    hi = n if max_len is None else max(1, min(n, max_len))
    lo = max(1, min(min_len, hi))
    if focus and max_ops > 0:
        k = max(1, max_ops // 2)
        ops = st.tuples(st.lists(perturbation(kinds=focus), max_size=k),
                        st.lists(perturbation(kinds=kinds), max_size=max_ops - k)
                        ).map(lambda ab: (*ab[0], *ab[1]))
    else:
        ops = st.lists(perturbation(kinds=kinds), max_size=max_ops).map(tuple)
    # the length is drawn before the start, so that a failure shrinks to a short window
    # around it rather than to a long one from the beginning
    return st.integers(lo, hi).flatmap(lambda length: st.builds(
        p.Perturbed, st.integers(0, max(0, n - length)), st.just(length), ops))


def perturbed_traces(base: Trace, **kw: object) -> st.SearchStrategy[Trace]:
    """The perturbed traces themselves (see :func:`perturbed` for the keywords)."""
    return perturbed(base, **kw).map(lambda ex: ex.build(base))  # type: ignore[arg-type]
