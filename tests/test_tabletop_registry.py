"""Every tabletop task is registered: its task class in ``tasks.TASKS``, an env of it from
``registry.make`` with the robot's joints and the task's in ``qpos``, its expert from
``registry.make_expert`` with a config override, and that config's class."""

from __future__ import annotations

import pytest

from envs import registry
from envs.tabletop import (
    basketball,
    box,
    boxplace,
    drag,
    hanger,
    hockey,
    laptop,
    meat,
    robot,
    scoop,
    tasks,
)
from envs.tabletop import expert as tabletop_expert
from envs.tabletop.env import Tabletop

# name, task class, module of its expert, an expert-config override, grasping expert
CASES = [
    ("basketball_in_hoop", basketball.BasketballInHoop, basketball, {"carry_clearance": 0.05}, True),
    ("close_box", box.CloseBox, box, {"travel_height": 0.3}, False),
    ("close_laptop_lid", laptop.CloseLaptopLid, laptop, {}, False),
    ("reach_and_drag", drag.ReachAndDrag, drag, {"reach": 0.08}, True),
    ("move_hanger", hanger.MoveHanger, hanger, {"carry_clearance": 0.05}, True),
    ("hockey", hockey.Hockey, hockey, {"push_speed": 0.006}, True),
    ("meat_on_grill", meat.MeatOnGrill, meat, {"carry_clearance": 0.05}, True),
    ("scoop_with_spatula", scoop.ScoopWithSpatula, scoop, {"lift_speed": 0.003}, True),
]  # fmt: skip


@pytest.mark.parametrize("name, task_cls, module, override, grasping", CASES)
def test_registered(name, task_cls, module, override, grasping):
    assert name in registry.names()
    assert tasks.TASKS[name] is task_cls
    env = registry.make(name, render=False)
    assert isinstance(env, Tabletop) and env.task.name == name
    assert env.mj_model.nq == robot.NQ + task_cls.nq
    assert callable(registry.make_expert(name, env, **override))
    cfg = registry.spec(name).expert_config_cls()
    assert isinstance(cfg, module.ExpertConfig)
    assert isinstance(cfg, tabletop_expert.GraspConfig) == grasping


@pytest.mark.parametrize("name", ["boxplace_object_milk", "boxplace_spatial_centre"])
def test_boxplace_tasks_registered(name):
    env = registry.make(name, render=False)
    assert env.task is boxplace.TASKS[name] and env.mj_model.nq == robot.NQ + env.task.nq
    assert callable(registry.make_expert(name, env, carry_clearance=0.05))
    assert isinstance(registry.spec(name).expert_config_cls(), tabletop_expert.PlaceConfig)


def test_unknown_expert_field_is_an_error():
    env = registry.make("close_box", render=False)
    with pytest.raises(ValueError, match="unknown close_box expert config field"):
        registry.make_expert("close_box", env, carry_clearance=0.05)
