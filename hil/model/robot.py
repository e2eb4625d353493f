"""The kinematic stub of the thesis robot: a :class:`~hil.plant.Plant` on a terrain.

``RobotModel(robot, terrain, seed)`` integrates the 16 cylinders from the drive, places the
feet by forward kinematics, rests the body on them (:mod:`hil.model.body`), and senses
pots, tilt switches and foot switches (:mod:`hil.model.sensors`) with the channel
numbering and calibration of the robot description.  All randomness (pot noise, switch
calibration, slip, the uneven ground's layout when given by name) comes from ``seed``.

Loads on the cylinders (fractions of the full-pressure force, see
:mod:`hil.model.cylinders` and ``docs/kinematic-model.md``):

* α/β of a foot on the ground carry its share of the weight (``WEIGHT_LOAD`` × share),
  which slows extension and speeds contraction; in the air only the leg's own weight.
* γ of a foot on the ground drags the body along the carpet (``STANCE_FRICTION``,
  opposing the motion either way) and carries the weight's component along the slope in
  proportion to the weight the foot carries; in the air, only ``AIR_FRICTION``.
* δ of a foot on the ground scuffs the foot sideways (``LATERAL_FRICTION``).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from math import trunc

from gateway.robot import LEG_NAMES, RobotDescription, load_robot
from hil.exceptions import ModelError
from hil.model.body import Body
from hil.model.cylinders import V_FREE, integrate_strokes
from hil.model.geometry import (
    HIP_X_M,
    HIP_Y_M,
    LEG_MASS_KG,
    MASS_KG,
    LegGeometry,
    leg_geometry,
)
from hil.model.sensors import TiltSwitches, pot_noise_table
from hil.terrain import Slope, Terrain, parse_terrain

__all__ = ["AIR_FRICTION", "STANCE_FRICTION", "WEIGHT_LOAD", "ModelSnapshot", "RobotModel"]

WEIGHT_LOAD = 0.85  #: α/β load of a leg carrying the whole robot
LEG_WEIGHT_LOAD = 0.03  #: α/β load of a leg in the air (its own weight)
STANCE_FRICTION = 0.35  #: γ load of a stance leg dragging the body on the carpet
SLOPE_LOAD = 5.3  #: γ load per unit sin(slope) of the weight along the slope (all stance legs)
#: fraction of that load the stance legs share equally, the rest in proportion to the weight
#: on each foot: 0 in the derivation (a foot grips by its weight); studies vary it as a
#: stand-in for legs coupled through the body (``studies/terrain_order.py``)
SLOPE_SHARING = 0.0
AIR_FRICTION = 0.05  #: γ / δ load of a leg in the air
LATERAL_FRICTION = 0.30  #: δ load of a foot on the ground
MAX_SUBSTEP_S = 0.005  #: integration step
N_CH = 16
_PHASE_POSITION = {0: 0.0, 3: 1.0, 2: 0.667, 1: 0.333}  #: where a leg starts each phase


@dataclass(frozen=True, slots=True)
class ModelSnapshot:
    """The model's state at one instant, for logs, plots and tests.

    Angles in degrees (pitch nose up, roll left side up, relative to gravity); lengths in m.
    """

    t_us: int
    x: float
    y: float
    z: float
    pitch_deg: float
    roll_deg: float
    contact: tuple[bool, bool, bool, bool]
    strokes: tuple[float, ...]
    falls: int
    supported: bool


class RobotModel:
    """The thesis robot on a terrain, as a plant driven in device time.

    Parameters
    ----------
    robot
        The robot description (default: the packaged thesis robot).
    terrain
        A :class:`~hil.terrain.Terrain` or a specification for
        :func:`~hil.terrain.parse_terrain` (the uneven ground's layout then comes from
        ``seed``).
    seed
        The one seed of every random choice of the model.
    start_us
        Device time at which the model starts.
    """

    def __init__(
        self,
        robot: RobotDescription | None = None,
        terrain: Terrain | str = "flat",
        seed: int = 0,
        start_us: int = 0,
    ) -> None:
        self.robot = robot if robot is not None else load_robot()
        self.seed = seed
        rng = random.Random(seed)
        self.terrain = parse_terrain(terrain, seed) if isinstance(terrain, str) else terrain
        self._rng = rng
        self.t_us = start_us
        legs = self.robot.legs
        if tuple(leg.name for leg in legs) != LEG_NAMES:
            raise ModelError(f"robot legs must be {LEG_NAMES}, got {[leg.name for leg in legs]}")
        gait = self.robot.gait
        pss = self.robot.cpp.initial_pss  # digits LF LB RF RB
        phase = {"LF": int(pss[0]), "LB": int(pss[1]), "RF": int(pss[2]), "RB": int(pss[3])}
        # Per leg: valve channel of α, β, γ, δ; per channel: stroke, free speed, calibration.
        self._valves: list[tuple[int, int, int, int]] = []
        self._geom: list[LegGeometry] = []
        self._left: list[bool] = []
        self._front: list[bool] = []
        self._foot_bit: list[int] = []
        self.strokes = [0.0] * N_CH
        self._v_free = [0.0] * N_CH
        self._adc_of_valve = [0] * N_CH
        self._cal: list[tuple[float, float]] = [(0.0, 0.0)] * N_CH
        for leg in legs:
            cyl = leg.cylinders
            vals = tuple(c.valve for c in cyl)
            self._valves.append((vals[0], vals[1], vals[2], vals[3]))
            self._geom.append(leg_geometry(leg.front))
            self._left.append(leg.side == "left")
            self._front.append(leg.front)
            self._foot_bit.append(1 << leg.foot_di)
            init = (
                gait.stance,
                gait.stance,
                leg.swing_to_gamma(_PHASE_POSITION[phase[leg.name]]),
                gait.delta_neutral,
            )
            for k, c in enumerate(cyl):
                self.strokes[c.valve] = init[k]
                self._v_free[c.valve] = V_FREE[k]
                self._adc_of_valve[c.valve] = c.adc
                self._cal[c.valve] = (float(c.raw_min), float(c.raw_max - c.raw_min))
        self._fk = []
        for i, geo in enumerate(self._geom):
            va, vb, vg, vd = self._valves[i]
            self._fk.append((va, vb, vg, vd, (
                geo.front,
                self._left[i],
                geo.thigh,
                geo.shank,
                geo.foot,
                geo.hip_pitch_mid - 0.5 * geo.hip_pitch_range,
                geo.hip_pitch_range,
                geo.knee_bend_max,
                geo.knee_bend_min - geo.knee_bend_max,
                geo.ankle_bend_max,
                geo.ankle_bend_min - geo.ankle_bend_max,
                geo.hip_roll_mid - 0.5 * geo.hip_roll_range,
                geo.hip_roll_range,
                HIP_X_M if geo.front else -HIP_X_M,
            )))
        #: per channel: the load (extend sense) and the friction of the substep (_set_loads);
        #: δ's load and α's and β's friction are always 0.0
        self._loads = [0.0] * N_CH
        self._fric = [0.0] * N_CH
        #: per leg: the valve channels of α β γ δ and whether it is a front leg
        self._legs_io = tuple((*v, f) for v, f in zip(self._valves, self._front, strict=True))
        plane = type(self.terrain) in (Terrain, Slope)
        self.body = Body(self.terrain.height, self.terrain.slope_deg(), rng, plane)
        self.tilt = TiltSwitches(rng)
        table = pot_noise_table(rng)
        self._noise_n = len(table)
        self._noise = table + table[:N_CH]  # wrap-around: 16 consecutive values from any i
        self._noise_i = rng.randrange(self._noise_n)
        self._noise_stride = 2 * rng.randrange(1, 1000) + 1
        # raw[k] is valve channel k's pot; A/D channel j reads the pot of valve order[j]
        valve_of_adc = [0] * N_CH
        for k in range(N_CH):
            valve_of_adc[self._adc_of_valve[k]] = k
        self._adc_order = None if valve_of_adc == list(range(N_CH)) else valve_of_adc
        self._adc_max = (1 << self.robot.adc_bits) - 1
        self._cal_lo = [lo + 0.5 for lo, _ in self._cal]  # + 0.5: int() then rounds
        self._cal_span = [span for _, span in self._cal]
        # Whether a reading can leave 0..adc_max at all: the strokes stay within 0..1
        # (integrate_strokes clamps them) and the noise within the table's extremes, so with
        # the calibration well inside the converter's range (1 count of margin for rounding)
        # sense() skips the clamp.
        ends = [(lo, lo + span) for lo, span in zip(self._cal_lo, self._cal_span, strict=True)]
        lowest = min(min(e) for e in ends)
        highest = max(max(e) for e in ends)
        self._may_clip = (
            lowest + min(table) - 1.0 < 0.0 or highest + max(table) + 1.0 > self._adc_max
        )
        self._body_mass = MASS_KG - 4 * LEG_MASS_KG
        self._cog_k = 0.5 * LEG_MASS_KG / MASS_KG  # the hips are symmetric: they sum to 0
        self._feet = self._foot_positions()
        self.body.settle(self._feet, self._cog(self._feet))
        self._update_tilt(0.0)

    # ------------------------------------------------------------------ kinematics
    def _foot_positions(self) -> list[tuple[float, float, float]]:
        """Feet of the four legs in the body frame (level body), as :func:`foot_position`."""
        s = self.strokes
        sin = math.sin
        cos = math.cos
        out = []
        hip_y = HIP_Y_M
        for va, vb, vg, vd, k in self._fk:
            front, left, thigh, shank, foot, p0, pr, kn0, knr, an0, anr, r0, rr, hx = k
            g = s[vg] if front else 1.0 - s[vg]
            pitch = p0 + g * pr
            hk = 0.5 * (kn0 + s[vb] * knr)
            ha = 0.5 * (an0 + s[va] * anr)
            # foot_position's ``sign * 0.5 * bend`` (sign -1 for a front leg) as the sign of
            # the sum: negating is exact, so this is the same arithmetic without the products
            if front:
                a1 = pitch - hk
                a2 = pitch + hk
                a3 = pitch - ha
            else:
                a1 = pitch + hk
                a2 = pitch - hk
                a3 = pitch + ha
            fx = thigh * sin(a1) + shank * sin(a2) + foot * sin(a3)
            down = thigh * cos(a1) + shank * cos(a2) + foot * cos(a3)
            roll = r0 + s[vd] * rr
            lateral = hip_y + down * sin(roll)
            out.append((hx + fx, lateral if left else -lateral, -down * cos(roll)))
        return out

    def _cog(self, feet: list[tuple[float, float, float]]) -> tuple[float, float]:
        """COG in the body frame: the body's mass at the centre, each leg's at mid-leg."""
        mx = 0.0
        my = 0.0
        for i in range(4):
            hx = HIP_X_M if self._front[i] else -HIP_X_M
            hy = HIP_Y_M if self._left[i] else -HIP_Y_M
            mx += 0.5 * (hx + feet[i][0])
            my += 0.5 * (hy + feet[i][1])
        return (LEG_MASS_KG * mx / MASS_KG, LEG_MASS_KG * my / MASS_KG)

    def _set_loads(self) -> None:
        body = self.body
        loads = self._loads
        fric = self._fric
        slope_all = SLOPE_LOAD * body.slope_sin
        share = body.share
        sharing = SLOPE_SHARING
        if sharing:
            even = sharing / (body.contact.count(True) or 1)
            share = [(1.0 - sharing) * w + even for w in share]
        contact = body.contact
        weight = body.share
        for i, (va, vb, vg, vd, front) in enumerate(self._legs_io):
            if contact[i]:
                w = WEIGHT_LOAD * weight[i] + LEG_WEIGHT_LOAD
                loads[va] = w
                loads[vb] = w
                # Weight along the slope pushes the foot forward relative to the body
                # (downhill is back): extension for a front leg's γ, contraction for a back's.
                # Each stance leg carries the weight's component along the slope in
                # proportion to the weight it carries (the foot's grip is its friction),
                # less the part SLOPE_SHARING spreads evenly.
                slope = slope_all * share[i]
                loads[vg] = -slope if front else slope
                fric[vg] = STANCE_FRICTION
                fric[vd] = LATERAL_FRICTION
            else:
                # In the air the leg's own weight pulls the foot down (helps extension).
                loads[va] = -LEG_WEIGHT_LOAD
                loads[vb] = -LEG_WEIGHT_LOAD
                loads[vg] = 0.0
                fric[vg] = AIR_FRICTION
                fric[vd] = AIR_FRICTION
            # (loads[vd], fric[va] and fric[vb] are always 0.0: __init__ sets them once)

    def _update_tilt(self, dt: float) -> None:
        b = self.body
        self.tilt.update(
            math.atan(b.a), math.atan(b.b), b.vx, b.vy, b.impact, b.impact_a, b.impact_b, dt
        )

    # ------------------------------------------------------------------ Plant
    def advance(self, t_us: int, drive: Sequence[float]) -> None:
        """Integrate from the model's time to ``t_us`` under ``drive`` (16 floats in -1..1).

        Raises
        ------
        ModelError
            ``drive`` is not 16 values within -1..1, or ``t_us`` is before the model's time.
        """
        if len(drive) != N_CH:
            raise ModelError(f"drive must have {N_CH} values, got {len(drive)}")
        if not (min(drive) >= -1.0 and max(drive) <= 1.0):
            bad = next(k for k, u in enumerate(drive) if not -1.0 <= u <= 1.0)
            raise ModelError(f"drive[{bad}] = {drive[bad]!r} is outside -1..1")
        if t_us < self.t_us:
            raise ModelError(f"time went back: advance to {t_us} µs, model is at {self.t_us} µs")
        self.advance_unchecked(t_us, drive)

    def advance_unchecked(self, t_us: int, drive: Sequence[float]) -> None:
        """:meth:`advance` without its checks, for callers that guarantee them.

        ``drive`` must be 16 values within -1..1 and ``t_us`` not before the model's time
        (the in-process loop checks each valve's drive once, when it first sees it).
        """
        remaining = (t_us - self.t_us) * 1e-6
        self.t_us = t_us
        strokes = self.strokes
        loads = self._loads
        fric = self._fric
        v_free = self._v_free
        body = self.body
        tilt_update = self.tilt.update
        k = self._cog_k
        atan = math.atan
        while remaining > 1e-9:
            dt = MAX_SUBSTEP_S if remaining > MAX_SUBSTEP_S else remaining
            remaining -= dt
            self._set_loads()
            integrate_strokes(strokes, drive, loads, fric, v_free, dt)
            # the feet and the COG (as :meth:`_cog` sums them, in one pass: the hot path)
            self._feet = feet = self._foot_positions()
            f0, f1, f2, f3 = feet
            cog = (k * (f0[0] + f1[0] + f2[0] + f3[0]), k * (f0[1] + f1[1] + f2[1] + f3[1]))
            body.step(feet, cog, dt)
            # the tilt switches (:meth:`_update_tilt`, inline)
            tilt_update(
                atan(body.a), atan(body.b), body.vx, body.vy,
                body.impact, body.impact_a, body.impact_b, dt,
            )

    def sense(self) -> tuple[tuple[int, ...], int]:
        """Raw A/D counts by A/D channel (16) and the 12 digital-input bits."""
        i = self._noise_i
        # int(lo + x * span + n) per channel (math.trunc is int() of a float, without the
        # type call)
        raw = tuple([
            trunc(lo + x * span + n)
            for lo, span, x, n in zip(
                self._cal_lo, self._cal_span, self.strokes, self._noise[i : i + N_CH], strict=True
            )
        ])
        self._noise_i = (i + self._noise_stride) % self._noise_n
        top = self._adc_max
        if self._may_clip and (min(raw) < 0 or max(raw) > top):
            raw = tuple([0 if v < 0 else top if v > top else v for v in raw])
        order = self._adc_order
        adc = raw if order is None else tuple([raw[k] for k in order])
        di = self.tilt.state
        contact = self.body.contact
        bits = self._foot_bit
        if contact[0]:
            di |= bits[0]
        if contact[1]:
            di |= bits[1]
        if contact[2]:
            di |= bits[2]
        if contact[3]:
            di |= bits[3]
        return adc, di

    # ------------------------------------------------------------------ inspection
    @property
    def distance_m(self) -> float:
        """Distance walked along the walking direction since the start (m)."""
        return self.body.x

    @property
    def falls(self) -> int:
        return self.body.falls

    @property
    def feet(self) -> list[tuple[float, float, float]]:
        """The feet in the body frame (level body), shape (4, 3), order LF RF LB RB (m)."""
        return list(self._feet)

    def stability_margin(self) -> float | None:
        """Static stability margin (m) of the robot now (:meth:`Body.stability_margin`).

        The distance of the centre of gravity inside the triangle of the three feet on the
        ground, negative when it lies outside (the body tips toward the lifted foot); None
        unless exactly three feet touch.
        """
        return self.body.stability_margin()

    def snapshot(self) -> ModelSnapshot:
        """The current state (a copy)."""
        b = self.body
        return ModelSnapshot(
            t_us=self.t_us,
            x=b.x,
            y=b.y,
            z=b.z,
            pitch_deg=math.degrees(math.atan(b.a)),
            roll_deg=math.degrees(math.atan(b.b)),
            contact=(b.contact[0], b.contact[1], b.contact[2], b.contact[3]),
            strokes=tuple(self.strokes),
            falls=b.falls,
            supported=b.supported,
        )
