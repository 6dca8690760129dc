"""Task registry: one place that maps a task name to its env, config and expert."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from brax.envs.base import Env

from envs.insertion import env as insertion_env
from envs.insertion import expert as insertion_expert
from envs.pusht import env as pusht_env
from envs.pusht import expert as pusht_expert
from envs.tabletop import basketball as tabletop_basketball
from envs.tabletop import box as tabletop_box
from envs.tabletop import drag as tabletop_drag
from envs.tabletop import drawer as tabletop_drawer
from envs.tabletop import env as tabletop_env
from envs.tabletop import expert as tabletop_expert
from envs.tabletop import hanger as tabletop_hanger
from envs.tabletop import hockey as tabletop_hockey
from envs.tabletop import laptop as tabletop_laptop
from envs.tabletop import meat as tabletop_meat


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """How to build a task.

    Attributes:
      config_cls: the env's frozen config dataclass.
      env_cls: the env class, constructed from a config.
      expert_config_cls: the scripted expert's config dataclass.
      make_expert: ``(env, expert_config) -> expert(state, key) -> action``.
      stl_interval: recorded steps per STL sampling interval (1 s at the task's rate).
      stl_inputs: step infos [E, T, ...] -> (pos, rot, target_pos, target_rot,
        rot_kind) of the object the STL metrics follow.
    """

    config_cls: type
    env_cls: Callable[[Any], Env]
    expert_config_cls: type
    make_expert: Callable[[Env, Any], Callable]
    stl_interval: int
    stl_inputs: Callable[[dict], tuple]


def _pusht_stl_inputs(info: dict) -> tuple:
    block, target = info["block_pose"], info["target_pose"][:, 0]
    return block[..., :2], block[..., 2], target[:, :2], target[:, 2], "yaw"


def _pusht_expert(env: pusht_env.PushT, cfg: pusht_expert.ExpertConfig) -> Callable:
    """The expert plans absolute targets; convert them to the env's action mode."""
    plan = pusht_expert.make_expert(env.goal_pose, cfg)

    def expert(state, key):
        return env.action_from_target(state.pipeline_state.qpos, plan(state, key))

    return expert


def _insertion_stl_inputs(info: dict) -> tuple:
    tool, target = info["tool_pose"], info["target_pose"][:, 0]
    return tool[..., :3], tool[..., 5], target[:, :3], target[:, 5], "yaw"


def _close_laptop_lid_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the close-laptop-lid task (the config's default task is
    slide block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_laptop.CloseLaptopLid.name))


def _close_box_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the close-box task (the config's default task is slide
    block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_box.CloseBox.name))


def _open_drawer_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the open-drawer task (the config's default task is slide
    block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_drawer.OpenDrawer.name))


def _basketball_in_hoop_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the basketball-in-hoop task (the config's default task is
    slide block to target)."""
    return tabletop_env.Tabletop(
        dataclasses.replace(cfg, task=tabletop_basketball.BasketballInHoop.name)
    )


def _reach_and_drag_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the reach-and-drag task (the config's default task is slide
    block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_drag.ReachAndDrag.name))


def _meat_on_grill_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the meat-on-grill task (the config's default task is slide
    block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_meat.MeatOnGrill.name))


def _move_hanger_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the move-hanger task (the config's default task is slide
    block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_hanger.MoveHanger.name))


def _hockey_env(cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with the hockey task (the config's default task is slide block
    to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=tabletop_hockey.Hockey.name))


TASKS: dict[str, TaskSpec] = {
    "insertion": TaskSpec(
        config_cls=insertion_env.InsertionConfig,
        env_cls=insertion_env.Insertion,
        expert_config_cls=insertion_expert.ExpertConfig,
        make_expert=insertion_expert.make_expert,
        stl_interval=10,
        stl_inputs=_insertion_stl_inputs,
    ),
    "pusht": TaskSpec(
        config_cls=pusht_env.PushTConfig,
        env_cls=pusht_env.PushT,
        expert_config_cls=pusht_expert.ExpertConfig,
        make_expert=_pusht_expert,
        stl_interval=10,
        stl_inputs=_pusht_stl_inputs,
    ),
    "slide_block_to_target": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=tabletop_env.Tabletop,
        expert_config_cls=tabletop_expert.ExpertConfig,
        make_expert=tabletop_expert.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "close_laptop_lid": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_close_laptop_lid_env,
        expert_config_cls=tabletop_laptop.ExpertConfig,
        make_expert=tabletop_laptop.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "close_box": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_close_box_env,
        expert_config_cls=tabletop_box.ExpertConfig,
        make_expert=tabletop_box.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "open_drawer": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_open_drawer_env,
        expert_config_cls=tabletop_drawer.ExpertConfig,
        make_expert=tabletop_drawer.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "basketball_in_hoop": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_basketball_in_hoop_env,
        expert_config_cls=tabletop_basketball.ExpertConfig,
        make_expert=tabletop_basketball.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "reach_and_drag": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_reach_and_drag_env,
        expert_config_cls=tabletop_drag.ExpertConfig,
        make_expert=tabletop_drag.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "meat_on_grill": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_meat_on_grill_env,
        expert_config_cls=tabletop_meat.ExpertConfig,
        make_expert=tabletop_meat.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "move_hanger": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_move_hanger_env,
        expert_config_cls=tabletop_hanger.ExpertConfig,
        make_expert=tabletop_hanger.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    "hockey": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=_hockey_env,
        expert_config_cls=tabletop_hockey.ExpertConfig,
        make_expert=tabletop_hockey.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
}


def names() -> list[str]:
    """Registered task names."""
    return sorted(TASKS)


def spec(name: str) -> TaskSpec:
    """The task's spec; ValueError naming the known tasks for an unknown name."""
    if name not in TASKS:
        raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}")
    return TASKS[name]


def _build(cls: type, overrides: dict[str, Any], what: str) -> Any:
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown {what} field(s) {unknown}; valid fields: {sorted(fields)}")
    return cls(**overrides)


def make(name: str, **overrides: Any) -> Env:
    """Builds task ``name`` with config fields overridden by keyword."""
    s = spec(name)
    return s.env_cls(_build(s.config_cls, overrides, f"{name} config"))


def make_expert(name: str, env: Env, **overrides: Any) -> Callable:
    """The task's scripted expert ``(state, key) -> action`` for ``env``."""
    s = spec(name)
    return s.make_expert(env, _build(s.expert_config_cls, overrides, f"{name} expert config"))
