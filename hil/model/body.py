"""The body on its feet: contact, height, pitch and roll, tipping, falls, progression.

Quasi-static contact
--------------------
The body is a rigid plate carried by four legs whose lengths come from the cylinders.
For leg ``i`` with its foot at horizontal offset ``(x_i, y_i)`` from the body origin and
hanging ``e_i`` below the hip plane, the hip plane must pass at least ``r_i = h(foot) + e_i``
above that point (``h`` the terrain height).  Gravity lowers the centre of gravity (COG) as
far as the feet allow, so the resting hip plane is the lowest plane on or above all four
points: the upper concave envelope of the points at the COG, i.e. the plane through the
three feet whose triangle contains the COG and is highest there.  Those three feet carry
the weight, in the proportions of the COG's barycentric coordinates; the fourth is free.
A foot that lifts out of a triangle containing the COG makes the body rock onto another
triangle - onto the lifted foot's corner if no other triangle contains the COG.

Dynamics
--------
When the resting plane is *higher* than the body (a leg pushes), the body follows at
once: the legs are stiff and the cylinder speed already limits the motion.  When it is
*lower* (support taken away), the body tips like an inverted pendulum about the line of
the feet still in contact: ``ρ'' = g/h · (ρ + d/h)`` with ``d`` the COG's horizontal distance
beyond that line - slow at first, so a swing that ends quickly is caught, a slow one is
not.  It stops where the resting plane is reached (the impact jolts the tilt switches).
If no triangle of feet contains the COG at all, nothing can catch it; beyond
``FALL_TILT_DEG`` of tilt a fall is counted and the robot is set back on its feet level
(the operator rights it), keeping its leg posture.

Progression
-----------
Feet in contact stay where they are on the ground, so the body moves by minus the mean
body-frame displacement of the feet in contact, less a slip fraction that grows with speed
(thesis 6.2.1: the faster, the more slippage) and with the uphill slope (feet slip back on
an incline; the body runs ahead on a decline).  Yaw is not modelled (straight walking).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from hil.model.geometry import COG_HEIGHT_M

__all__ = [
    "CONTACT_TOL_M",
    "FALL_TILT_DEG",
    "RISE_M",
    "Body",
    "support_plane",
    "triangle_margin",
]

G = 9.81
#: a foot this close to the resting plane touches the carpet pile (its switch is closed)
CONTACT_TOL_M = 0.008
#: the ground under a foot in the air rising by more than this in one step, into the foot,
#: is an obstacle's face the foot ran into (not ground it came down onto)
RISE_M = 0.0005
BODY_TAU_S = 0.10  #: lag of the body velocity behind the stance feet's push
FALL_TILT_DEG = 20.0  #: tilt beyond which the body cannot be caught (point of no return)
SLIP_BASE = 0.05  #: fraction of the stance-foot travel lost to slip on flat carpet
SLIP_PER_SPEED = 0.3  #: additional slip fraction per m/s of foot speed
SLIP_PER_SLOPE = 1.5  #: additional slip per unit sin(uphill slope) (negative downhill)
SLIP_NOISE = 0.04  #: spread (uniform ±) of the slip fraction, per step
_EPS_BARY = -1e-9
#: a pushing leg carries a tipping body straight onto its resting plane only within this
#: (tan of the angle, ≈ 1.1°); farther away the tip goes on
SNAP_TAN = 0.02
FREE_LEVER_M = 0.5  #: lever used when fewer than two feet touch: the body falls freely
_TRIANGLES = ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3))
_FALL_TAN = math.tan(math.radians(FALL_TILT_DEG))
_FALL_TAN2 = _FALL_TAN * _FALL_TAN


def support_plane(
    px: list[float], py: list[float], pr: list[float], cx: float, cy: float
) -> tuple[float, float, float, int, float, float, float] | None:
    """The resting plane of the body: the highest foot triangle containing the COG.

    Parameters
    ----------
    px, py
        Horizontal foot offsets from the body origin, shape (4,).
    pr
        Height the hip plane must clear above each foot's ground point, shape (4,).
    cx, cy
        Horizontal offset of the COG.

    Returns
    -------
    tuple or None
        ``(Z, A, B, tri, w1, w2, w3)``: the plane ``z = Z + A x + B y``, the index of the
        triangle in ``((0,1,2), (0,1,3), (0,2,3), (1,2,3))`` and the barycentric weights of
        the COG in it; None if no triangle contains the COG.
    """
    # The four triangles unrolled (the hot path of the model), each as the loop
    # "for (i, j, k) in _TRIANGLES" would compute it: edges from the first corner i,
    # det = ax·by − bx·ay, barycentric l2, l3, l1, and the plane's height zc at the COG;
    # ``tests/model/test_support_plane.py`` checks it against that loop.
    x0, x1, x2, x3 = px
    y0, y1, y2, y3 = py
    r0, r1, r2, r3 = pr
    e = _EPS_BARY
    best = -1
    best_z = 0.0
    w1 = w2 = w3 = 0.0  # the best triangle's barycentric weights
    ax = x1 - x0
    ay = y1 - y0
    qx = cx - x0
    qy = cy - y0
    # (0, 1, 2)
    bx = x2 - x0
    by = y2 - y0
    det = ax * by - bx * ay
    if not -1e-12 < det < 1e-12:
        l2 = (qx * by - bx * qy) / det
        l3 = (ax * qy - qx * ay) / det
        l1 = 1.0 - l2 - l3
        if not (l1 < e or l2 < e or l3 < e):
            best = 0
            best_z = l1 * r0 + l2 * r1 + l3 * r2
            w1, w2, w3 = l1, l2, l3
    # (0, 1, 3)
    bx = x3 - x0
    by = y3 - y0
    det = ax * by - bx * ay
    if not -1e-12 < det < 1e-12:
        l2 = (qx * by - bx * qy) / det
        l3 = (ax * qy - qx * ay) / det
        l1 = 1.0 - l2 - l3
        if not (l1 < e or l2 < e or l3 < e):
            zc = l1 * r0 + l2 * r1 + l3 * r3
            if best < 0 or zc > best_z:
                best = 1
                best_z = zc
                w1, w2, w3 = l1, l2, l3
    # (0, 2, 3)
    ax = x2 - x0
    ay = y2 - y0
    det = ax * by - bx * ay
    if not -1e-12 < det < 1e-12:
        l2 = (qx * by - bx * qy) / det
        l3 = (ax * qy - qx * ay) / det
        l1 = 1.0 - l2 - l3
        if not (l1 < e or l2 < e or l3 < e):
            zc = l1 * r0 + l2 * r2 + l3 * r3
            if best < 0 or zc > best_z:
                best = 2
                best_z = zc
                w1, w2, w3 = l1, l2, l3
    # (1, 2, 3)
    ax = x2 - x1
    ay = y2 - y1
    bx = x3 - x1
    by = y3 - y1
    det = ax * by - bx * ay
    if not -1e-12 < det < 1e-12:
        qx = cx - x1
        qy = cy - y1
        l2 = (qx * by - bx * qy) / det
        l3 = (ax * qy - qx * ay) / det
        l1 = 1.0 - l2 - l3
        if not (l1 < e or l2 < e or l3 < e):
            zc = l1 * r1 + l2 * r2 + l3 * r3
            if best < 0 or zc > best_z:
                best = 3
                w1, w2, w3 = l1, l2, l3
    if best < 0:
        return None
    i, j, k = _TRIANGLES[best]
    x1 = px[i]
    y1 = py[i]
    r1 = pr[i]
    ax = px[j] - x1
    ay = py[j] - y1
    az = pr[j] - r1
    bx = px[k] - x1
    by = py[k] - y1
    bz = pr[k] - r1
    det = ax * by - bx * ay
    a = (az * by - bz * ay) / det
    b = (ax * bz - bx * az) / det
    return (r1 - a * x1 - b * y1, a, b, best, w1, w2, w3)


def triangle_margin(px: list[float], py: list[float], cx: float, cy: float) -> float:
    """Signed distance (m) of the point ``(cx, cy)`` inside a triangle: the static margin.

    Parameters
    ----------
    px, py
        The triangle's corners (horizontal foot offsets), shape (3,), in either winding.
    cx, cy
        The point (the COG's horizontal offset).

    Returns
    -------
    float
        The distance to the nearest edge, positive inside the triangle, negative outside
        (then, for a point beyond one edge, the distance to that edge's line).
    """
    area2 = (px[1] - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (py[1] - py[0])
    if -1e-12 < area2 < 1e-12:
        raise ValueError("the three feet are in line: they make no triangle")
    sign = 1.0 if area2 > 0.0 else -1.0
    margin = math.inf
    for k in range(3):
        x1, y1 = px[k], py[k]
        ex = px[(k + 1) % 3] - x1
        ey = py[(k + 1) % 3] - y1
        d = sign * (ex * (cy - y1) - ey * (cx - x1)) / math.hypot(ex, ey)
        if d < margin:
            margin = d
    return margin


class Body:
    """Pose, contacts, load shares, tipping state, progression and falls of the body.

    ``z`` is the world height of the body origin (centre of the hip plane); ``a`` and
    ``b`` are the slopes of the hip plane (``tan(pitch)``, nose up positive, and
    ``tan(roll)``, left side up positive); ``x``, ``y`` the world position.
    """

    def __init__(
        self,
        height: Callable[[float, float], float],
        slope_deg: float,
        rng: random.Random,
        plane: bool = False,
    ) -> None:
        self._height = height
        #: a plane terrain's height is x · tan(slope): computed inline (hot path)
        self._plane_tan = math.tan(math.radians(slope_deg)) if plane else None
        self.slope_sin = math.sin(math.radians(slope_deg))
        self._rng = rng
        self.x = 0.0
        self.y = 0.0
        self.z = 0.6
        self.a = 0.0
        self.b = 0.0
        self.vx = 0.0  #: body velocity (m/s) over the last step
        self.vy = 0.0
        self.tip_rate = 0.0  #: angular rate (rad/s) of an ongoing tip
        self.tip_angle = 0.0  #: angle tipped since the tip began (rad)
        self.impact = 0.0  #: angular rate (rad/s) at the last impact, decays (tilt switches)
        self.impact_a = 0.0  #: direction of that impact: unit components in pitch / roll
        self.impact_b = 0.0
        self.falls = 0
        self.supported = True
        self.contact = [True, True, True, True]
        self.share = [0.25, 0.25, 0.25, 0.25]  #: fraction of the weight on each foot
        self.against = [False, False, False, False]  #: foot stopped against an obstacle face
        self._ground = [0.0, 0.0, 0.0, 0.0]  #: ground height under each foot, last step
        self._fx = [0.0, 0.0, 0.0, 0.0]
        self._fy = [0.0, 0.0, 0.0, 0.0]
        self._r = [0.0, 0.0, 0.0, 0.0]
        self._cog_at = (0.0, 0.0)  #: the COG offset against the feet offsets _fx, _fy
        #: the feet (body frame) at the last step, shape (4, 3)
        self._prev: list[tuple[float, float, float]] | None = None

    # ------------------------------------------------------------------ helpers
    def _points(
        self, feet: list[tuple[float, float, float]], cog: tuple[float, float]
    ) -> tuple[float, float, float]:
        """Fill foot offsets / clearances for the current tilt; return COG offset and h."""
        a = self.a
        b = self.b
        height = self._height
        x0 = self.x
        y0 = self.y
        fx = self._fx
        fy = self._fy
        r = self._r
        e_sum = 0.0
        tan = self._plane_tan
        z = self.z
        contact = self.contact
        against = self.against
        ground = self._ground
        if tan is not None:
            # a plane: its height is x · tan(slope), inline (the hot path)
            for i in range(4):
                fxi, fyi, fzi = feet[i]
                e = -fzi
                e_sum += e
                # A tilted rigid robot swings its feet (below the hips) the other way from
                # its COG (above them): offsets to first order in the tilt.
                px = fxi + e * a
                fx[i] = px
                fy[i] = fyi + e * b
                r[i] = (x0 + px) * tan + e
        else:
            for i in range(4):
                fxi, fyi, fzi = feet[i]
                e = -fzi
                e_sum += e
                px = fxi + e * a
                py = fyi + e * b
                fx[i] = px
                fy[i] = py
                g = height(x0 + px, y0 + py)
                ri = g + e
                if contact[i]:
                    against[i] = False
                else:
                    # A foot in the air that the ground rose into (it moved sideways into
                    # an obstacle's face, rather than coming down onto it) is stopped
                    # against the face: it neither climbs onto it nor carries the body
                    # until it is lifted clear.
                    gap = ri - (z + a * px + b * py)
                    if gap <= 0.0:
                        against[i] = False
                    elif against[i] or (gap > CONTACT_TOL_M and g > ground[i] + RISE_M):
                        against[i] = True
                        ri = z + a * px + b * py - 2.0 * CONTACT_TOL_M
                ground[i] = g
                r[i] = ri
        cx = cog[0] - COG_HEIGHT_M * a
        cy = cog[1] - COG_HEIGHT_M * b
        self._cog_at = (cx, cy)
        return cx, cy, 0.25 * e_sum + COG_HEIGHT_M

    def settle(self, feet: list[tuple[float, float, float]], cog: tuple[float, float]) -> None:
        """Put the body straight into its resting pose (start of a run).

        The tilt moves the feet's offsets, so the resting plane is iterated a few times.
        """
        sp = None
        for _ in range(4):
            cx, cy, _h = self._points(feet, cog)
            sp = support_plane(self._fx, self._fy, self._r, cx, cy)
            if sp is None:
                self.a = 0.0
                self.b = 0.0
                self.z = max(self._r)
                break
            self.z, self.a, self.b = sp[0], sp[1], sp[2]
        self.tip_rate = 0.0
        self.tip_angle = 0.0
        self.supported = sp is not None
        self._contacts(sp)
        self._prev = list(feet)

    def _contacts(self, sp: tuple[float, float, float, int, float, float, float] | None) -> None:
        z = self.z
        a = self.a
        b = self.b
        fx = self._fx
        fy = self._fy
        r = self._r
        contact = self.contact
        for i in range(4):
            contact[i] = z + a * fx[i] + b * fy[i] - r[i] <= CONTACT_TOL_M
        share = self.share
        if sp is not None and self.supported:
            share[0] = share[1] = share[2] = share[3] = 0.0
            i, j, k = _TRIANGLES[sp[3]]
            share[i] = sp[4]
            share[j] = sp[5]
            share[k] = sp[6]
        else:
            n = contact.count(True)
            w = 1.0 / n if n else 0.0
            for i in range(4):
                share[i] = w if contact[i] else 0.0

    def stability_margin(self) -> float | None:
        """The static stability margin now: the COG's distance inside its support triangle.

        Returns
        -------
        float or None
            :func:`triangle_margin` (m) of the COG in the triangle of the three feet in
            contact, both as the last :meth:`step` placed them for the body's tilt; None
            unless exactly three feet touch the ground.
        """
        idx = [i for i in range(4) if self.contact[i]]
        if len(idx) != 3:
            return None
        cx, cy = self._cog_at
        return triangle_margin([self._fx[i] for i in idx], [self._fy[i] for i in idx], cx, cy)

    # ------------------------------------------------------------------ step
    def step(
        self, feet: list[tuple[float, float, float]], cog: tuple[float, float], dt: float
    ) -> None:
        """Advance the body by ``dt`` s given the feet (body frame, level) and the COG.

        Parameters
        ----------
        feet
            ``(x, y, z)`` of each foot in the body frame, shape (4, 3), order LF RF LB RB.
        cog
            Horizontal COG position in the body frame ``(x, y)``.
        dt
            Time step (s).
        """
        if self._prev is None:
            self.settle(feet, cog)
            return
        cx, cy, h = self._points(feet, cog)
        fx = self._fx
        fy = self._fy
        r = self._r
        sp = support_plane(fx, fy, r, cx, cy)
        z = self.z
        a = self.a
        b = self.b
        if sp is None:
            # No triangle of feet contains the COG: tip over the hull edge toward the COG.
            self.supported = False
            mx = 0.25 * (fx[0] + fx[1] + fx[2] + fx[3])
            my = 0.25 * (fy[0] + fy[1] + fy[2] + fy[3])
            dx = cx - mx
            dy = cy - my
            dn = math.hypot(dx, dy) or 1.0
            self.tip_rate += G / h * (self.tip_angle + 0.02) * dt
            step = self.tip_rate * dt
            self.tip_angle += step
            self.a = a - step * dx / dn
            self.b = b - step * dy / dn
        else:
            tz, ta, tb = sp[0], sp[1], sp[2]
            pen = 0.0
            for i in range(4):
                d = r[i] - (z + a * fx[i] + b * fy[i])
                if d > pen:
                    pen = d
            drop = (z + a * cx + b * cy) - (tz + ta * cx + tb * cy)
            pushing = pen > 1e-6
            # the turn onto the resting plane, when it matters (it is the same value below)
            turn = -1.0
            lifts = False
            if pushing and self.tip_rate > 0.0:
                turn = math.hypot(ta - a, tb - b)
                lifts = turn > SNAP_TAN
            if lifts:
                # A leg pushing while the body tips lifts it out of the ground; it does not
                # carry it at once onto a resting plane far from its attitude (through a
                # lifted foot): the tip goes on from the lifted pose.
                z += pen
                self.z = z
                drop -= pen
            if (pushing and not lifts) or drop <= 1e-5:
                # A leg pushes (or the body is at rest): it follows the feet at once.
                if self.tip_rate > 0.0:
                    self._impact(ta - a, tb - b)
                self.z, self.a, self.b = tz, ta, tb
                self.supported = True
            else:
                self.supported = False
                lever = self._lever(cx, cy)
                self.tip_rate += G / h * (self.tip_angle + lever / h) * dt
                step = self.tip_rate * dt
                dist = (turn if turn >= 0.0 else math.hypot(ta - a, tb - b)) + drop / h
                if step >= dist:
                    self._impact(ta - a, tb - b)
                    self.z, self.a, self.b = tz, ta, tb
                    self.supported = True
                else:
                    f = step / dist
                    self.tip_angle += step
                    self.z = z + f * (tz - z)
                    self.a = a + f * (ta - a)
                    self.b = b + f * (tb - b)
        if self.a * self.a + self.b * self.b > _FALL_TAN2:
            self.falls += 1
            self.impact = 0.0
            self.settle_level(feet, cog)
            sp = None
        self._contacts(sp if self.supported else None)
        self._progress(feet, dt)
        if self.impact > 0.0:
            decay = 1.0 - dt / 0.06
            self.impact *= decay if decay > 0.0 else 0.0  # max(0.0, decay), without the call

    def settle_level(
        self, feet: list[tuple[float, float, float]], cog: tuple[float, float]
    ) -> None:
        """Right the robot after a fall: level, on its longest leg, then let it settle."""
        self.a = 0.0
        self.b = 0.0
        self._points(feet, cog)
        self.z = max(self._r)
        self.tip_rate = 0.0
        self.tip_angle = 0.0
        self.supported = False

    def _impact(self, da: float, db: float) -> None:
        n = math.hypot(da, db)
        if n > 1e-9 and self.tip_rate > self.impact:
            self.impact = self.tip_rate
            self.impact_a = da / n
            self.impact_b = db / n
        self.tip_rate = 0.0
        self.tip_angle = 0.0

    def _lever(self, cx: float, cy: float) -> float:
        """Horizontal distance of the COG beyond the line of the feet still in contact."""
        z = self.z
        a = self.a
        b = self.b
        fx = self._fx
        fy = self._fy
        r = self._r
        idx = []
        for i in range(4):
            if z + a * fx[i] + b * fy[i] - r[i] <= CONTACT_TOL_M:
                idx.append(i)
        if len(idx) < 2:
            return FREE_LEVER_M
        # Of the pairs of contact feet, the hinge is the one the COG lies farthest beyond.
        best = 0.0
        for m in range(len(idx)):
            for n in range(m + 1, len(idx)):
                i = idx[m]
                j = idx[n]
                ex = fx[j] - fx[i]
                ey = fy[j] - fy[i]
                ln = math.hypot(ex, ey)
                if ln < 1e-9:
                    continue
                d = abs((cx - fx[i]) * ey - (cy - fy[i]) * ex) / ln
                if d > best:
                    best = d
        return best if best > 0.005 else 0.005

    def _progress(self, feet: list[tuple[float, float, float]], dt: float) -> None:
        prev = self._prev
        assert prev is not None
        sx = 0.0
        sy = 0.0
        wsum = 0.0
        contact = self.contact
        share = self.share
        for i in range(4):
            if contact[i]:
                # A foot grips in proportion to the weight it carries; one merely touching
                # (being unloaded or set down) slides instead of dragging the body along.
                w = share[i] + 0.02
                x, y, _z = feet[i]
                px, py, _pz = prev[i]
                sx += w * (x - px)
                sy += w * (y - py)
                wsum += w
        self._prev = list(feet)
        if wsum == 0.0 or dt <= 0.0:
            return
        n = wsum
        mx = sx / n
        my = sy / n
        speed = math.hypot(mx, my) / dt
        slip = (
            SLIP_BASE
            + SLIP_PER_SPEED * speed
            + SLIP_PER_SLOPE * self.slope_sin
            + SLIP_NOISE * (2.0 * self._rng.random() - 1.0)
        )
        keep = 1.0 - slip
        keep = 0.0 if keep < 0.0 else 1.6 if keep > 1.6 else keep
        # The body (16 kg on loose joints) follows the feet's push with a lag: its velocity
        # relaxes toward the kinematic one; the difference is taken up by the joints / slip.
        k = dt / BODY_TAU_S
        if k > 1.0:
            k = 1.0
        self.vx += (-mx * keep / dt - self.vx) * k
        self.vy += (-my * keep / dt - self.vy) * k
        self.x += self.vx * dt
        self.y += self.vy * dt
