"""The kinematic stub of the thesis robot (no physics engine): see ``docs/kinematic-model.md``.

:class:`RobotModel` is a :class:`~hil.plant.Plant`: geometry and forward kinematics
(:mod:`.geometry`), pneumatic cylinders (:mod:`.cylinders`), the body on its feet
(:mod:`.body`) and the sensors (:mod:`.sensors`).
"""

from hil.model.robot import ModelSnapshot, RobotModel

__all__ = ["ModelSnapshot", "RobotModel"]
