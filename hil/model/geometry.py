"""Dimensions of the thesis robot and the forward kinematics of its legs (thesis 3.1-3.2).

Frames
------
Body frame: origin in the plane of the four hips at the centre of the body, ``x`` forward,
``y`` to the left, ``z`` up.  A foot position is returned in the body frame, assuming the
body is level (the body pose is applied by :mod:`hil.model.body`).

Joints from strokes
-------------------
Each cylinder drives one joint through a short lever; over its stroke the joint angle is
taken as linear in the stroke fraction ``s`` (0 = contracted, 1 = extended).  The angle
ranges are chosen so that the leg reproduces the robot's figures: about 73 cm high
standing upright, a hip swing whose a→d foot travel (≈ 0.24 m) gives the thesis's
6-7 m/min at a 500 ms walking cycle interval, and a lift of the foot between the neutral
stance (α/β at 0.6) and the swing posture (α/β at 0.3) of about 70 mm, just above the
65 mm obstacle limit of thesis 6.2.2 (see ``docs/kinematic-model.md``).

* γ (hip pitch): a front leg swings forward by extending γ, a back leg by contracting it
  (thesis 3.5.2.1), so the forward swing fraction is ``g = s`` (front) / ``1 - s`` (back).
* δ (hip roll): extending pushes the foot outward.
* β (knee) and α (ankle): extending straightens the joint and lengthens the leg.
  Front legs bend at the knee the other way round from back legs (a dog's elbow points
  back, its stifle forward), which is what makes the two leg shapes differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "BODY_HEIGHT_M",
    "BODY_LENGTH_M",
    "BODY_WIDTH_M",
    "COG_HEIGHT_M",
    "HIP_X_M",
    "HIP_Y_M",
    "LEG_MASS_KG",
    "MASS_KG",
    "LegGeometry",
    "foot_position",
    "leg_geometry",
]

BODY_LENGTH_M = 0.71  #: overall length (thesis 3.1)
BODY_WIDTH_M = 0.28  #: overall width (thesis 3.1)
BODY_HEIGHT_M = 0.73  #: height standing upright (thesis 3.1)
MASS_KG = 16.0  #: total mass (thesis 3.1)
LEG_MASS_KG = 1.2  #: one leg (aluminium limbs, two cylinders on it); the rest is the body
HIP_X_M = 0.27  #: fore-aft distance of a hip from the body centre
HIP_Y_M = 0.115  #: lateral distance of a hip from the body centre
COG_HEIGHT_M = 0.10  #: centre of gravity of the body above the hip plane (valves, boards)
BODY_TOP_M = 0.16  #: top of the body frame above the hip plane


@dataclass(frozen=True, slots=True)
class LegGeometry:
    """Link lengths (m) and joint-angle ranges (rad) of one leg."""

    front: bool
    thigh: float
    shank: float
    foot: float
    hip_pitch_mid: float  #: hip pitch at the middle of the forward swing (forward positive)
    hip_pitch_range: float  #: hip pitch over the full γ stroke
    hip_roll_mid: float  #: hip roll (outward positive) at δ stroke 0.5
    hip_roll_range: float  #: hip roll over the full δ stroke
    knee_bend_max: float  #: knee bend at β stroke 0 (fully contracted)
    knee_bend_min: float  #: knee bend at β stroke 1
    ankle_bend_max: float  #: ankle bend at α stroke 0
    ankle_bend_min: float  #: ankle bend at α stroke 1


_FRONT = LegGeometry(
    front=True,
    thigh=0.25,
    shank=0.25,
    foot=0.07,
    hip_pitch_mid=math.radians(1.0),
    hip_pitch_range=math.radians(36.0),
    hip_roll_mid=math.radians(3.0),
    hip_roll_range=math.radians(16.0),
    knee_bend_max=math.radians(105.0),
    knee_bend_min=math.radians(0.0),
    ankle_bend_max=math.radians(50.0),
    ankle_bend_min=math.radians(0.0),
)

_BACK = LegGeometry(
    front=False,
    thigh=0.24,
    shank=0.26,
    foot=0.07,
    hip_pitch_mid=math.radians(-1.0),
    hip_pitch_range=math.radians(36.0),
    hip_roll_mid=math.radians(3.0),
    hip_roll_range=math.radians(16.0),
    knee_bend_max=math.radians(105.0),
    knee_bend_min=math.radians(0.0),
    ankle_bend_max=math.radians(50.0),
    ankle_bend_min=math.radians(0.0),
)


def leg_geometry(front: bool) -> LegGeometry:
    """The link lengths and joint ranges of a front or a back leg."""
    return _FRONT if front else _BACK


def foot_position(
    geom: LegGeometry, left: bool, s_alpha: float, s_beta: float, s_gamma: float, s_delta: float
) -> tuple[float, float, float]:
    """Foot position in the body frame of a level body, from the four stroke fractions.

    Parameters
    ----------
    geom
        The leg's geometry (:func:`leg_geometry`).
    left
        Whether the leg is on the left side (``y > 0``).
    s_alpha, s_beta, s_gamma, s_delta
        Stroke fractions 0..1.

    Returns
    -------
    tuple[float, float, float]
        ``(x, y, z)`` in metres; ``z`` is negative (the foot is below the hip plane).
    """
    g = s_gamma if geom.front else 1.0 - s_gamma
    pitch = geom.hip_pitch_mid + (g - 0.5) * geom.hip_pitch_range
    knee = geom.knee_bend_max + s_beta * (geom.knee_bend_min - geom.knee_bend_max)
    ankle = geom.ankle_bend_max + s_alpha * (geom.ankle_bend_min - geom.ankle_bend_max)
    # Thigh and shank fold about the hip-foot line (a zig-zag leg); the front knee points
    # back, the back knee forward.  Unequal thigh/shank lengths shift the foot fore-aft.
    sign = -1.0 if geom.front else 1.0
    a1 = pitch + sign * 0.5 * knee
    a2 = pitch - sign * 0.5 * knee
    a3 = pitch + sign * 0.5 * ankle
    fx = geom.thigh * math.sin(a1) + geom.shank * math.sin(a2) + geom.foot * math.sin(a3)
    down = geom.thigh * math.cos(a1) + geom.shank * math.cos(a2) + geom.foot * math.cos(a3)
    roll = geom.hip_roll_mid + (s_delta - 0.5) * geom.hip_roll_range
    hip_x = HIP_X_M if geom.front else -HIP_X_M
    lateral = HIP_Y_M + down * math.sin(roll)
    return (hip_x + fx, lateral if left else -lateral, -down * math.cos(roll))
