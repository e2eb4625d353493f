"""A tiny closed-loop toy plant for the controller's tests and benchmark (not the hil stub).

Each cylinder's stroke moves at ``speed · duty`` per second while its valve extends or
contracts; a foot touches the ground when its leg is long enough (α+β)/2 >= ``ground``; the
body tilts toward the side whose supporting legs are shorter.  Optional seeded disturbances
close tilt switches at random to exercise Balance, LegDown and Protect.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_proto.messages import Valve, ValveMode
from gateway.robot import RobotDescription


@dataclass(frozen=True, slots=True)
class Sample:
    """The four STATE fields the controller reads."""

    sample_seq: int
    t_us: int
    adc: tuple[int, ...]
    di: int


class ToyPlant:
    """Kinematics only: strokes integrate valve commands; contacts and tilt follow from them.

    Parameters
    ----------
    robot
        The robot description (channels, calibration, DI bits).
    speed
        Stroke fraction per second at 100 % duty.
    disturb
        Probability per tick of a tilt-switch pulse (0 = none).
    seed
        Seed of the disturbance RNG.
    """

    def __init__(
        self,
        robot: RobotDescription,
        *,
        speed: float = 3.3,
        ground: float = 0.5,
        load: float = 0.35,
        disturb: float = 0.0,
        seed: int = 1,
    ) -> None:
        self.robot = robot
        self.dt = 1.0 / robot.tick_hz
        self.speed = speed
        self.ground = ground
        self.load = load  # γ speed factor while the foot carries the body
        self.disturb = disturb
        self.rng = random.Random(seed)
        g = robot.gait
        # strokes per leg: α, β, γ, δ — start standing at swing position per the initial PSS
        start_p = {0: g.a, 3: g.d, 2: g.c, 1: g.b}
        pss = robot.cpp.initial_pss  # digits LF LB RF RB
        phase = {"LF": int(pss[0]), "LB": int(pss[1]), "RF": int(pss[2]), "RB": int(pss[3])}
        self.s: list[list[float]] = [
            [g.stance, g.stance, leg.swing_to_gamma(start_p[phase[leg.name]]), g.delta_neutral]
            for leg in robot.legs
        ]
        self.seq = 0
        self.pulse = 0  # remaining ticks of a disturbance
        self.pulse_bits = 0

    def apply(self, command: Sequence[Valve]) -> None:
        """Integrate one tick under ``command`` (16 channels)."""
        k0 = self.speed * self.dt / 100.0
        for leg, strokes in zip(self.robot.legs, self.s, strict=True):
            loaded = (strokes[0] + strokes[1]) / 2.0 >= self.ground
            for j, cyl in enumerate(leg.cylinders):
                v = command[cyl.valve]
                k = k0 * self.load if j == 2 and loaded else k0
                if v.mode == ValveMode.EXTEND:
                    strokes[j] = min(1.0, strokes[j] + k * v.duty)
                elif v.mode == ValveMode.CONTRACT:
                    strokes[j] = max(0.0, strokes[j] - k * v.duty)
        self.seq += 1

    def sample(self) -> Sample:
        robot = self.robot
        adc = [512] * 16
        di = 0
        ext = []
        for leg, strokes in zip(robot.legs, self.s, strict=True):
            for j, cyl in enumerate(leg.cylinders):
                adc[cyl.adc] = cyl.to_raw(strokes[j])
            e = (strokes[0] + strokes[1]) / 2.0
            down = e >= self.ground
            if down:
                di |= 1 << leg.foot_di
            ext.append(e if down else None)
        inp = robot.inputs

        # legs LF RF LB RB: pitch = front support minus back support, roll = left minus right
        def mean(vals: list[float | None]) -> float:
            got = [v for v in vals if v is not None]
            return sum(got) / len(got) if got else 0.0

        pitch = mean([ext[0], ext[1]]) - mean([ext[2], ext[3]])  # > 0: nose up
        roll = mean([ext[0], ext[2]]) - mean([ext[1], ext[3]])  # > 0: left side up
        for value, low_pos, low_neg in (
            (pitch, ("tilt_back_5", "tilt_back_10"), ("tilt_front_5", "tilt_front_10")),
            (roll, ("tilt_right_5", "tilt_right_10"), ("tilt_left_5", "tilt_left_10")),
        ):
            names = low_pos if value > 0 else low_neg
            if abs(value) > 0.2:
                di |= 1 << getattr(inp, names[0])
            if abs(value) > 0.4:
                di |= 1 << getattr(inp, names[1])
        if self.disturb:
            if self.pulse == 0 and self.rng.random() < self.disturb:
                self.pulse = self.rng.randint(1, 12)
                self.pulse_bits = 1 << self.rng.choice(
                    (inp.tilt_front_5, inp.tilt_back_5, inp.tilt_left_5, inp.tilt_right_5)
                )
            if self.pulse:
                self.pulse -= 1
                di |= self.pulse_bits
        return Sample(self.seq, self.seq * 1_000_000 // robot.tick_hz, tuple(adc), di)
