"""The model-based stages a generated dance passes after G, and which of them a model uses.

G (:mod:`choreo.model.generator`) makes joint angles from music; what keeps the robot standing on them
is model-based and lives below the network, in :mod:`choreo.body.support`, :mod:`choreo.body.balance` and
:mod:`choreo.body.stepping`. A :class:`StageConfig` says which stages a trained model's dances go
through (it is saved beside G's config in the checkpoint, :mod:`choreo.model.checkpoint`), and
:func:`build_stages` builds them for a robot about G's base pose:

- ``plant_feet``: :func:`choreo.body.support.plant_feet`, both soles exactly where the base pose has
  them and the CoM over them;
- ``balance_filter``: after it, :class:`choreo.body.balance.BalanceFilter`, the ZMP kept under the feet;
- ``limit_reaction``: with them, :class:`choreo.body.reaction.ReactionLimit`, the upper body held back
  where the feet cannot give the floor reaction the dance asks for (tip, twist);
- ``servo_lag``: the balance filter measures the ZMP of the motion the servos make of the dance
  (:func:`choreo.motion.servo_response.design_response`) and leads its shifts by their delay;
- ``step_feet``: instead of these, :class:`choreo.body.stepping.Stepper`, the feet stepping where G's go.

The built stages have ``apply(angles (T, J)) -> (T, J)``: rad, the robot's J joints in
``robot.joint_names`` order, at 100 frames/s, the result inside the joint limits.
This module imports those below it; none of them imports it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from choreo.body.balance import DanceStabilizer
from choreo.body.stepping import TRAINING_STEPS, Stepper
from choreo.body.support import leg_mask
from choreo.motion.servo_response import design_response
from choreo.robot.model import Robot

FLAGS = ("plant_feet", "balance_filter", "step_feet", "limit_reaction", "servo_lag")
"""StageConfig's fields (the first three were once GeneratorConfig's)."""


@dataclass(frozen=True)
class StageConfig:
    """Which stages act on a model's dances (all off: G's angles as they are)."""

    plant_feet: bool = False  # choreo.body.support.plant_feet makes the double support exact
    balance_filter: bool = False  # after it, choreo.body.balance.BalanceFilter keeps the ZMP under the feet
    step_feet: bool = False  # instead of both, choreo.body.stepping.Stepper: the feet step where G's go
    limit_reaction: bool = False  # with planted feet, the upper body held back where they cannot hold it
    servo_lag: bool = False  # the balance filter works on the motion the servos make (their lag), not the commands

    @classmethod
    def none(cls) -> StageConfig:
        """No stages."""
        return cls()

    @property
    def any(self) -> bool:
        """Whether any stage acts (then the dances need the robot)."""
        return self.plant_feet or self.balance_filter or self.step_feet or self.limit_reaction

    def to_dict(self) -> dict[str, bool]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StageConfig:
        """From :meth:`to_dict`'s dict; a missing flag is off, an unknown key a ValueError."""
        unknown = set(d) - set(FLAGS)
        if unknown:
            raise ValueError(f"unknown stage flags {sorted(unknown)}; known: {list(FLAGS)}")
        return cls(**{k: bool(v) for k, v in d.items()})

    @classmethod
    def split(cls, generator_config: dict[str, Any]) -> tuple[dict[str, Any], StageConfig]:
        """A generator config dict saved before the stages had their own config (the three flags in
        it) as ``(the dict without them, their StageConfig)``; a newer dict comes back unchanged
        with no stages."""
        rest = {k: v for k, v in generator_config.items() if k not in FLAGS}
        return rest, cls(**{k: bool(generator_config[k]) for k in FLAGS if k in generator_config})


def build_stages(robot: Robot, config: StageConfig, base_pose: np.ndarray, guards: bool = True) -> Any:
    """The stages ``config`` asks for on ``robot`` about ``base_pose`` (J,) rad (G's base pose):
    a :class:`choreo.body.stepping.Stepper` (``step_feet``), else a :class:`choreo.body.balance.DanceStabilizer`
    (``plant_feet``, ``balance_filter``, ``limit_reaction``); None when it asks for none or the robot has no legs.
    Either has ``apply(angles (T, J)) -> (T, J)``. ``guards=False`` turns off the stepper's
    generation-time guards (its knee cap and ZMP guard), as training does."""
    if not config.any or not leg_mask(robot).any():
        return None
    base = np.asarray(base_pose, dtype=np.float64)
    if config.step_feet:
        return Stepper(robot, base) if guards else Stepper(robot, base, TRAINING_STEPS)
    servo = design_response(robot, base) if config.servo_lag and config.balance_filter else None
    return DanceStabilizer(robot, base, plant=config.plant_feet, balance=config.balance_filter,
                           limit=config.limit_reaction, servo=servo)
