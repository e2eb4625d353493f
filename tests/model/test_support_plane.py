"""The unrolled resting-plane search gives exactly what the plain loop over triangles gives."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from hil.model.body import _EPS_BARY, _TRIANGLES, support_plane

Plane = tuple[float, float, float, int, float, float, float] | None


def reference_support_plane(
    px: list[float], py: list[float], pr: list[float], cx: float, cy: float
) -> Plane:
    """The loop the hot path unrolls: every triangle, the highest one containing the COG."""
    best, best_z, bw = -1, 0.0, (0.0, 0.0, 0.0)
    for t, (i, j, k) in enumerate(_TRIANGLES):
        x1, y1 = px[i], py[i]
        ax, ay = px[j] - x1, py[j] - y1
        bx, by = px[k] - x1, py[k] - y1
        det = ax * by - bx * ay
        if -1e-12 < det < 1e-12:
            continue
        qx, qy = cx - x1, cy - y1
        l2 = (qx * by - bx * qy) / det
        l3 = (ax * qy - qx * ay) / det
        l1 = 1.0 - l2 - l3
        if l1 < _EPS_BARY or l2 < _EPS_BARY or l3 < _EPS_BARY:
            continue
        zc = l1 * pr[i] + l2 * pr[j] + l3 * pr[k]
        if best < 0 or zc > best_z:
            best, best_z, bw = t, zc, (l1, l2, l3)
    if best < 0:
        return None
    i, j, k = _TRIANGLES[best]
    x1, y1, r1 = px[i], py[i], pr[i]
    ax, ay, az = px[j] - x1, py[j] - y1, pr[j] - r1
    bx, by, bz = px[k] - x1, py[k] - y1, pr[k] - r1
    det = ax * by - bx * ay
    a = (az * by - bz * ay) / det
    b = (ax * bz - bx * az) / det
    return (r1 - a * x1 - b * y1, a, b, best, bw[0], bw[1], bw[2])


def near(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False)


#: feet near the four corners of a stance (LF RF LB RB), sometimes anywhere; COG near the
#: middle, so that most draws have one or more triangles containing it
front = st.one_of(near(0.05, 0.55), near(-0.6, 0.6))
back = st.one_of(near(-0.55, -0.05), near(-0.6, 0.6))
left = st.one_of(near(0.02, 0.35), near(-0.4, 0.4))
right = st.one_of(near(-0.35, -0.02), near(-0.4, 0.4))
heights = st.lists(near(0.3, 0.7), min_size=4, max_size=4)


@settings(max_examples=500, deadline=None)
@given(
    st.tuples(front, front, back, back), st.tuples(left, right, left, right), heights,
    near(-0.2, 0.2), near(-0.12, 0.12),
)
def test_the_unrolled_search_equals_the_loop_over_triangles_bit_for_bit(
    px: tuple[float, ...], py: tuple[float, ...], pr: list[float], cx: float, cy: float
) -> None:
    xs, ys = list(px), list(py)
    assert support_plane(xs, ys, pr, cx, cy) == reference_support_plane(xs, ys, pr, cx, cy)


def test_a_stance_of_four_feet_rests_on_the_highest_triangle_under_the_cog() -> None:
    px, py = [0.3, 0.3, -0.3, -0.3], [0.15, -0.15, 0.15, -0.15]
    pr = [0.50, 0.50, 0.50, 0.55]  # the RB foot stands on something
    sp = support_plane(px, py, pr, 0.0, 0.0)
    assert sp is not None and sp == reference_support_plane(px, py, pr, 0.0, 0.0)
    z, _a, _b, tri, *_ = sp
    assert 3 in _TRIANGLES[tri] and z > 0.5


def test_a_cog_outside_every_triangle_has_no_resting_plane() -> None:
    px, py, pr = [0.3, 0.3, -0.3, -0.3], [0.15, -0.15, 0.15, -0.15], [0.5] * 4
    assert support_plane(px, py, pr, 1.0, 0.0) is None
