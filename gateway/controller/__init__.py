"""The walking controller: four parallel Subsumption Architectures, the CPP and the learner.

``Controller(robot).step(state) -> StepResult`` is pure and deterministic (see
``docs/controller.md``).  The generic framework is :mod:`gateway.controller.framework`.
"""

from gateway.controller.controller import Controller, SensorState, StepResult
from gateway.controller.observation import LegObservation, Observation, walking_quality

__all__ = [
    "Controller",
    "LegObservation",
    "Observation",
    "SensorState",
    "StepResult",
    "walking_quality",
]
