"""One scripted expert per robosuite task; ``make_expert(task)`` builds the expert for a task name."""

from __future__ import annotations

from recorders.experts.base import Expert, ExpertAction, Phase, Target, drive_to, servo_action
from recorders.experts.door import DoorExpert
from recorders.experts.lift import LiftExpert
from recorders.experts.nut_assembly import NutAssemblyRoundExpert, NutAssemblySquareExpert
from recorders.experts.pick_place import (
    PickPlaceBreadExpert,
    PickPlaceCanExpert,
    PickPlaceCerealExpert,
    PickPlaceMilkExpert,
)
from recorders.experts.stack import StackExpert

EXPERTS: dict[str, type[Expert]] = {
    "Door": DoorExpert,
    "Lift": LiftExpert,
    "NutAssemblyRound": NutAssemblyRoundExpert,
    "NutAssemblySquare": NutAssemblySquareExpert,
    "PickPlaceBread": PickPlaceBreadExpert,
    "PickPlaceCan": PickPlaceCanExpert,
    "PickPlaceCereal": PickPlaceCerealExpert,
    "PickPlaceMilk": PickPlaceMilkExpert,
    "Stack": StackExpert,
}


def make_expert(task: str) -> Expert:
    if task not in EXPERTS:
        raise ValueError(f"no scripted expert for task {task!r} (have: {', '.join(sorted(EXPERTS))})")
    return EXPERTS[task]()


__all__ = ["EXPERTS", "Expert", "ExpertAction", "Phase", "Target", "drive_to", "make_expert", "servo_action"]
