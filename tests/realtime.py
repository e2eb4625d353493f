"""The one re-run policy for wall-clock cases.

A case that asserts a real-time bound (a rate, a deadline, a latency) on this shared
2-core machine can be failed by a scheduling stall of the *test* process, outside the
device under test.  Such a case gets at most four more whole runs, and passes only if one
complete run meets every bound unchanged; a device that misses its bounds fails all five.
"""

from __future__ import annotations

import pytest

realtime = pytest.mark.flaky(reruns=4, reruns_delay=1)
