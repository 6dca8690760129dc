"""Task registry: one place that maps a task name to its env, config and expert."""

from __future__ import annotations

import dataclasses
import functools
import importlib
from collections.abc import Callable, Iterable
from typing import Any

from brax.envs.base import Env

from envs.insertion import env as insertion_env
from envs.insertion import expert as insertion_expert
from envs.pusht import env as pusht_env
from envs.pusht import expert as pusht_expert
from envs.tabletop import boxplace as tabletop_boxplace
from envs.tabletop import env as tabletop_env
from envs.tabletop import expert as tabletop_expert
from envs.tabletop import libero_env as tabletop_libero_env
from envs.tabletop import libero_scene as tabletop_libero_scene
from envs.tabletop import tasks as tabletop_tasks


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
      success_rule: the env's ``success`` rule in a few words, for report headings where
        another rule's success sits beside it (Push-T's coverage rule); "" for none.
    """

    config_cls: type
    env_cls: Callable[[Any], Env]
    expert_config_cls: type
    make_expert: Callable[[Env, Any], Callable]
    stl_interval: int
    stl_inputs: Callable[[dict], tuple]
    success_rule: str = ""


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


def _tabletop_env(task: str, cfg: tabletop_env.TabletopConfig) -> tabletop_env.Tabletop:
    """The tabletop env with ``task``, whatever task the config names (its default is
    slide block to target)."""
    return tabletop_env.Tabletop(dataclasses.replace(cfg, task=task))


def _tabletop(task: Any, expert: Any) -> TaskSpec:
    """The spec of a tabletop ``task`` (class or instance) whose module ``expert`` holds its
    ``ExpertConfig`` and ``make_expert`` (the shared env, 1 s STL intervals at 20 Hz)."""
    return TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=functools.partial(_tabletop_env, task.name),
        expert_config_cls=expert.ExpertConfig,
        make_expert=expert.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    )


LIBERO_CONFIG = tabletop_libero_env.LiberoConfig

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
        success_rule="2 cm / 10 deg",
    ),
    # Push-T drawn as gym-pusht draws it (one 2-D frame, ``envs/pusht/look.py``).
    "pusht-gym-look": TaskSpec(
        config_cls=pusht_env.GymLookConfig,
        env_cls=pusht_env.PushT,
        expert_config_cls=pusht_expert.ExpertConfig,
        make_expert=_pusht_expert,
        stl_interval=10,
        stl_inputs=_pusht_stl_inputs,
        success_rule="2 cm / 10 deg",
    ),
    "slide_block_to_target": TaskSpec(
        config_cls=tabletop_env.TabletopConfig,
        env_cls=tabletop_env.Tabletop,
        expert_config_cls=tabletop_expert.ExpertConfig,
        make_expert=tabletop_expert.make_expert,
        stl_interval=20,
        stl_inputs=tabletop_env.stl_inputs,
    ),
    # The other Colosseum tasks, from the task list: each task's module holds its expert.
    **{
        name: _tabletop(task, importlib.import_module(task.__module__))
        for name, task in tabletop_tasks.TASKS.items()
        if isinstance(task, type) and task is not tabletop_tasks.SlideBlockToTarget
    },
    # The box pick-and-place stand-ins (``boxplace_object_milk`` ..), not LIBERO's tasks.
    **{name: _tabletop(task, tabletop_boxplace) for name, task in tabletop_boxplace.TASKS.items()},
    # LIBERO's own tasks from its files (``libero-object-00`` ..), on LIBERO's defaults:
    # 128 x 128 agent view and eye-in-hand, 20 Hz, DisDP's 260 steps.
    **{
        name: dataclasses.replace(_tabletop(task, tabletop_libero_scene), config_cls=LIBERO_CONFIG)
        for name, task in tabletop_libero_scene.TASKS.items()
    },
}


# Names retired, each with its task's name now: the box pick-and-place stand-ins were
# registered as ``libero_{object,spatial,goal}_*``, names easily taken for LIBERO's own
# tasks (``libero-object-00`` ..). No recorded run needs the old names, so they are not
# loaded: asking for one is an error naming the new one.
RENAMED: dict[str, str] = {
    name.replace("boxplace_", "libero_", 1): name for name in tabletop_boxplace.TASKS
}


def names() -> list[str]:
    """Registered task names."""
    return sorted(TASKS)


def check_names(tasks: Iterable[str]) -> None:
    """ValueError naming every unknown task among ``tasks`` (a retired name, ``RENAMED``,
    with its new name); nothing for known ones."""
    unknown = [t for t in tasks if t not in TASKS]
    if not unknown:
        return
    renamed = [t for t in unknown if t in RENAMED]
    if renamed:
        pairs = ", ".join(f"{t!r} is now {RENAMED[t]!r}" for t in renamed)
        raise ValueError(
            f"retired task name(s): {pairs} (box pick-and-place stand-ins, not LIBERO's "
            "tasks, which are libero-object-00 .. libero-goal-09); use the new name(s), "
            "and collect their demonstrations again (stores record the task's name)"
        )
    what = f"env {unknown[0]!r}" if len(unknown) == 1 else f"envs {unknown}"
    raise ValueError(f"unknown {what}; known envs: {', '.join(names())}")


def spec(name: str) -> TaskSpec:
    """The task's spec; ValueError naming the known tasks for an unknown name (and the new
    name for a retired one, ``RENAMED``)."""
    check_names([name])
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
