"""The recorded traces the properties are run over, and the Hypothesis settings for CI.

``FOURPHASE_PROPERTY_EXAMPLES=N`` raises the examples per property (10 by default, to keep
CI short); the long runs marked ``slow_properties`` run only when it is set.
"""

from __future__ import annotations

import os
from functools import cache

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from replay.perturb import Perturbed
from replay.reader import load_session
from replay.strategies import perturbed
from replay.trace import Trace, trace_from_session

from ..replay.sessions import CORPUS, DATA

EXAMPLES = int(os.environ.get("FOURPHASE_PROPERTY_EXAMPLES", "10"))

CI = settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])


@cache
def trace(name: str) -> Trace:
    return trace_from_session(load_session(DATA / name))[0]


NAMES = tuple(p.name for p in CORPUS)


def examples(focus: tuple[type, ...] = (), names: tuple[str, ...] = NAMES,
             max_len: int = 400) -> st.SearchStrategy[tuple[Trace, Perturbed]]:
    """(recorded trace, example) over the corpus; windows of at most ``max_len`` batches."""
    return st.sampled_from(names).flatmap(
        lambda n: st.tuples(st.just(trace(n)),
                            perturbed(trace(n), max_len=max_len, focus=focus)))
