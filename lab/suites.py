"""Robustness suites as data: named lists of conditions, all defined in this one file.

A condition is a name, the variation factors that draw each episode's look
(``mjxrobust.perturb``) and the camera reliability masks (DisDP Eq. 2) the
policy sees through. A suite is built for one task's env by ``make_suite``:
which geoms are the task's object, table, background and distractors comes
from ``TASK_GEOMS`` below (geom names of the task's MJCF), and camera offsets
are computed from the env's model, so the library stays task-agnostic.
Evaluation draws its episodes from the "eval" seed split
(``mjxrobust.rollout.episode_keys``), disjoint from the training split.

Suites:

* ``pusht-ood``: nominal + the DINOv2 Diffusion Policy OOD tests (Sec. IV):
  moderate and drastic block colour, scene camera lowered 9 cm, tool camera
  10 cm closer (a bar 10 cm shorter), tool camera rotated by +5 deg about
  each TCP axis.
* ``pusht-camera-mask``: each camera dropped (M = 0), and both.
* ``pusht-camera-noise``: each camera at M in {0.75, 0.5, 0.25}.
* ``pusht-colosseum``: The Colosseum's variation factors that Push-T can show,
  distractors included (three spare rendering-only objects of the MJCF, parked
  under the table, placed on the visible table by ``perturb.Distractors``).
* ``pusht-colosseum-mask``: those variations x {all cameras, scene dropped,
  tool dropped}, the grid of DisDP Fig. 3.

Tabletop suites, built for whichever tabletop task the env runs (``env.task.name``,
e.g. ``slide_block_to_target``, ``close_laptop_lid``, ``close_box``), on DisDP's four cameras
0 left shoulder, 1 right shoulder, 2 wrist, 3 front (DisDP Sec. 4.2):

* ``colosseum-noise``: nominal + each camera, then the pairs 01 and 12, noisy
  at M in {0.75, 0.5, 0.25} (the rows of DisDP Table 2).
* ``colosseum-mask``: nominal + cameras 0, 1, 2, 3 dropped singly (M = 0) and
  the pairs 01 (left and right shoulder dropped, wrist and front kept) and 12
  (right shoulder and wrist dropped, left shoulder and front kept): the rows of
  DisDP Table 3, whose columns name the masked cameras.
* ``colosseum-variations``: The Colosseum's no-variation setting and its 7
  factors (Pumacay et al., 2024: background texture, camera pose, distractors,
  light colour, object colour, table colour, table texture) crossed with those
  masks, 8 x 7 conditions (DisDP Sec. 4.2 RQ4, Fig. 3 and Appendix B).
* ``colosseum-factors``: no variation + the factors of the task's Colosseum config,
  all cameras on: the seven and, for the six tasks whose configs recolour a receiving
  object, receiver colour; then, where the config lists them, its physical factors
  (``mjxrobust.physics``, drawn per episode into the MJX model): object size, receiver
  size, object friction and object mass (``COLOSSEUM_PHYSICS``).

These four need DisDP's four cameras. LIBERO's tasks (``envs.tabletop.libero_scene``,
``libero-object-00`` .. ``libero-goal-09``) see through two, 0 agent view and 1
eye-in-hand, and are evaluated as DisDP's Tables 1 and 4 report them (Sec. 4.2: 25
rollouts per task and seed, ``default_episodes``, 3 seeds, 260 steps), one
task-conditioned run over a suite's ten tasks reported per task and as their mean:

* ``libero-spatial``, ``libero-object``, ``libero-goal``: the nominal condition, on each
  of that LIBERO suite's ten tasks (``LIBERO_SUITE_TASKS``, ``suite_tasks``): Table 1.
* ``libero-mask``: nominal + camera 0 dropped + camera 1 dropped (M = 0), on any of
  the 30: Table 4's rows of a suite.

The box pick-and-place stand-ins (``envs.tabletop.boxplace``, ``boxplace_*``; not
LIBERO's tasks) have the same two cameras:

* ``boxplace-mask``: ``libero-mask``'s conditions.
* ``boxplace-variations``: The Colosseum's no-variation setting and 7 factors crossed
  with those masks (8 x 3 conditions).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.pusht.env import PushT
from envs.tabletop import boxplace as tabletop_boxplace
from envs.tabletop import libero_scene as tabletop_libero_scene
from envs.tabletop import scene as tabletop_scene
from envs.tabletop import tasks as tabletop_tasks
from envs.tabletop.env import Tabletop
from mjxrobust import perturb
from mjxrobust import physics as physics_lib
from mjxrobust import render as render_lib
from mjxrobust.env import BatchEnv
from mjxrobust.render import RenderVariation


def _tabletop_roles(
    objects: tuple[str, ...], receiver: tuple[str, ...] = ()
) -> dict[str, tuple[str, ...]]:
    """Geom roles of a tabletop task: its ``objects`` (the manipulated object), its
    ``receiver`` (The Colosseum's receiving object, if any), and the scene's table, walls
    and spare distractors (``envs.tabletop.scene``), shared by every tabletop task."""
    return {
        "object": objects,
        "receiver": receiver,
        "table": ("table",),
        # The Colosseum's background texture covers the four walls, not the floor.
        "background": tabletop_scene.ROOM_GEOMS[1:],
        "distractors": tabletop_scene.DISTRACTOR_GEOMS,  # parked under the table
    }


def _flat(parts: tuple[tuple[str, ...], ...]) -> tuple[str, ...]:
    return tuple(g for part in parts for g in part)


# The Colosseum's object colour factors of its tasks, as each task declares them
# (``colosseum_parts``: per role, "object" for ``manip_obj_color`` and "receiver" for
# ``recv_obj_color``, one tuple of geoms per target shape of its config) and its
# distractor count (``colosseum_distractors``). The mapping is in docs/tabletop.md,
# "Factors".
COLOSSEUM_PARTS: dict[str, dict[str, tuple[tuple[str, ...], ...]]] = {
    name: dict(task.colosseum_parts)
    for name, task in tabletop_tasks.TASKS.items()
    if hasattr(task, "colosseum_parts")
}
COLOSSEUM_DISTRACTORS: dict[str, int] = {
    name: int(task.colosseum_distractors)
    for name, task in tabletop_tasks.TASKS.items()
    if hasattr(task, "colosseum_distractors")
}
# The Colosseum's physical factors of its tasks, as each task declares them
# (``colosseum_physics``: factor -> entries (roles, low, high, same), one per entry of its
# config; the roles' geoms as in ``colosseum_parts``), and those a task leaves out with
# the reason (``colosseum_physics_left_out``). The mapping is in docs/tabletop.md.
COLOSSEUM_PHYSICS: dict[str, dict[str, tuple[Any, ...]]] = {
    name: dict(task.colosseum_physics)
    for name, task in tabletop_tasks.TASKS.items()
    if hasattr(task, "colosseum_physics")
}
COLOSSEUM_PHYSICS_LEFT_OUT: dict[str, dict[str, str]] = {
    name: dict(task.colosseum_physics_left_out)
    for name, task in tabletop_tasks.TASKS.items()
    if hasattr(task, "colosseum_physics_left_out")
}
# Our names of The Colosseum's physical factors (its variation and name), in suite order.
PHYSICS_FACTORS: dict[str, tuple[str, str]] = {
    "object-size": ("Object size", "object_size, manip_obj_size"),
    "receiver-size": ("Receiver size", "object_size, recv_obj_size"),
    "object-friction": ("Object friction", "object_friction"),
    "object-mass": ("Object mass", "object_mass"),
}
# The Colosseum's spacing of distractors (RLBench SpawnBoundary.sample's min_distance).
DISTRACTOR_MIN_DISTANCE = 0.05


# Per task: geom names of the roles variation factors act on.
TASK_GEOMS: dict[str, dict[str, tuple[str, ...]]] = {
    "pusht": {
        "object": ("block_bar", "block_stem"),
        "table": ("table",),
        "background": (),  # nothing but the empty background beyond the table
        # Spare rendering-only objects parked under the table (pusht.xml).
        "distractors": ("distractor_0", "distractor_1", "distractor_2"),
    },
    # The ten tasks: The Colosseum's manipulated and receiving objects (COLOSSEUM_PARTS).
    **{
        task: _tabletop_roles(_flat(parts["object"]), _flat(parts.get("receiver", ())))
        for task, parts in COLOSSEUM_PARTS.items()
    },
}

# The box pick-and-place stand-ins: the item to move and its receptacle.
TASK_GEOMS.update(
    {name: _tabletop_roles(t.object_geoms()) for name, t in tabletop_boxplace.TASKS.items()}
)
# LIBERO's own tasks (``envs.tabletop.libero_scene``): the object to move and the basket.
TASK_GEOMS.update(
    {name: _tabletop_roles(t.object_geoms()) for name, t in tabletop_libero_scene.TASKS.items()}
)

# Per task: ((x_min, y_min), (x_max, y_max)) of the table, world frame, metres, that
# distractors are placed on. Push-T: a rectangle of the table that the scene camera
# sees whole, distractors' tops included (its 512 mm workspace less the strips near the
# bottom corners that the camera cuts off; tests/test_perturb.py checks the view),
# covering the goal and every initial block and tool position.
# Tabletop: the workspace in front of the robot that both shoulder cameras and the front
# camera see whole (``envs.tabletop.scene.DISTRACTOR_REGION``).
TABLE_REGIONS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "pusht": ((-0.22, -0.22), (0.22, 0.30)),
    # every tabletop task: Colosseum's, the box stand-ins and LIBERO's
    **{name: tabletop_scene.DISTRACTOR_REGION for name in tabletop_tasks.TASKS},
}

# DINOv2-DP colour tests. The paper's piece is white; "moderate" is a light
# brown close in RGB to it, "drastic" black, opposite in the spectrum. Our
# block is slate grey (0.47, 0.53, 0.60): moderate keeps every channel within
# 0.15 of it but turns it brown, drastic is black as in the paper.
MODERATE_OBJECT_RGB = (0.60, 0.52, 0.45)
DRASTIC_OBJECT_RGB = (0.05, 0.05, 0.05)
NOISE_LEVELS = (0.75, 0.5, 0.25)  # reliabilities M of pusht-camera-noise, colosseum-noise
# DisDP Tables 2 and 3's camera pairs (noisy or dropped together), by index (0 left,
# 1 right, 2 wrist, 3 front): the other pairs leave every method near zero success
# (DisDP Sec. 4.2).
COLOSSEUM_MASK_PAIRS = ((0, 1), (1, 2))
# DisDP's cameras 0-3 (Sec. 4.2); a tabletop env's optional overhead camera stays
# reliable in every condition.
DISDP_CAMERAS = tabletop_scene.CAMERA_ORDER
# The LIBERO suites DisDP evaluates (Sec. 4.2: Object, Spatial, Goal), by suite name: the
# registered names of their ten tasks, in LIBERO's order.
LIBERO_SUITE_TASKS: dict[str, tuple[str, ...]] = {
    suite.replace("_", "-"): tuple(t.name for t in members)
    for suite, members in tabletop_libero_scene.SUITES.items()
}
# DisDP's LIBERO protocol (Sec. 4.2): 25 rollouts per task and seed, 3 seeds, at most 260
# steps (the LIBERO env's own limit, ``libero_scene.EPISODE_STEPS``).
LIBERO_EPISODES = 25
DEFAULT_EPISODES = 100  # episodes per seed and condition of the other suites


@dataclasses.dataclass(frozen=True)
class Condition:
    """One evaluation condition.

    Attributes:
      name: identifier (results keys, ``--conditions``, file names).
      label: row label of the report tables.
      factors: variation factors applied in order to the env's nominal look.
      mask: reliability M per camera (env camera order); None = all reliable.
      noise_scale: slope of the pixel-noise std in 1 - M (``perturb.noise_std``).
      axis: curve this condition belongs to in the noise plot (e.g. a camera
        name), or None.
      level: its abscissa there, the noise level 1 - M.
      physics: physical factors (``mjxrobust.physics``) applied in order to the env's
        nominal model, drawn per episode (``sample_physics``).
    """

    name: str
    label: str
    factors: tuple[Any, ...] = ()
    mask: tuple[float, ...] | None = None
    noise_scale: float = perturb.DEFAULT_NOISE_SCALE
    axis: str | None = None
    level: float = 0.0
    physics: tuple[Any, ...] = ()

    def __post_init__(self):
        if self.mask is not None and any(not 0.0 <= m <= 1.0 for m in self.mask):
            raise ValueError(f"condition {self.name!r}: masks must lie in [0, 1], got {self.mask}")

    def sample(
        self,
        key: jax.Array,
        base: RenderVariation,
        num_cams: int,
        geom_xpos: jax.Array | None = None,
    ) -> tuple[RenderVariation, jax.Array, jax.Array]:
        """One episode's (variation, mask [C], noise scale []) of this condition;
        ``geom_xpos`` [G, 3]: the reset state's geom centres, for the factors that keep
        clear of the task's objects (``perturb.Distractors``)."""
        variation = perturb.Compose(self.factors).sample(key, base, geom_xpos)
        mask = (1.0,) * num_cams if self.mask is None else self.mask
        if len(mask) != num_cams:
            raise ValueError(
                f"condition {self.name!r} has {len(mask)} masks for {num_cams} cameras"
            )
        return variation, jnp.asarray(mask, jnp.float32), jnp.float32(self.noise_scale)

    def sample_physics(
        self, key: jax.Array, base: physics_lib.PhysicsVariation
    ) -> physics_lib.PhysicsVariation:
        """One episode's physical variation of this condition (``base`` when it has no
        physical factors)."""
        return physics_lib.compose_sample(self.physics, key, base)

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (factors by their dataclass repr)."""
        return {
            "name": self.name,
            "label": self.label,
            "factors": [repr(f) for f in self.factors],
            **({"physics": [repr(f) for f in self.physics]} if self.physics else {}),
            "mask": None if self.mask is None else list(self.mask),
            "noise_scale": self.noise_scale,
            "axis": self.axis,
            "level": self.level,
        }


@dataclasses.dataclass(frozen=True)
class Suite:
    """A named list of conditions for one task."""

    name: str
    task: str
    description: str
    conditions: tuple[Condition, ...]

    def __post_init__(self):
        names = [c.name for c in self.conditions]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if not names or dupes:
            raise ValueError(f"suite {self.name!r} needs unique condition names; repeated: {dupes}")

    @property
    def condition_names(self) -> list[str]:
        return [c.name for c in self.conditions]

    @property
    def has_physics(self) -> bool:
        """Whether any condition draws physical factors (else the model stays nominal)."""
        return any(c.physics for c in self.conditions)

    @property
    def has_masks(self) -> bool:
        """Whether any condition changes a camera's reliability (else masking is skipped)."""
        return any(c.mask is not None and min(c.mask) < 1.0 for c in self.conditions)

    def select(self, names: Sequence[str]) -> Suite:
        """The suite restricted to ``names`` (in the suite's order); all when empty."""
        if not names:
            return self
        unknown = [n for n in names if n not in self.condition_names]
        if unknown:
            raise ValueError(
                f"unknown condition(s) {unknown} in suite {self.name!r}; "
                f"conditions: {', '.join(self.condition_names)}"
            )
        keep = tuple(c for c in self.conditions if c.name in names)
        return dataclasses.replace(self, conditions=keep)


def revealed_groups(conditions: Sequence[Condition], mj_model: mujoco.MjModel) -> tuple[int, ...]:
    """Geom groups of the spare geoms that the conditions' factors put in view
    (``perturb.Distractors``), sorted."""
    return tuple(sorted({
        int(mj_model.geom_group[i]) for c in conditions for top in c.factors
        for f in perturb.leaf_factors(top) if isinstance(f, perturb.Distractors)
        for i in f.geom_ids
    }))  # fmt: skip


def textures_hidden(conditions: Sequence[Condition], env: BatchEnv) -> bool:
    """Whether the conditions texture geoms (``perturb.draws_textures``) that ``env``'s
    cameras draw flat."""
    cams = env.cameras
    if cams is None or cams.textures:
        return False
    return any(perturb.draws_textures(f) for c in conditions for f in c.factors)


def hidden_groups(conditions: Sequence[Condition], env: BatchEnv) -> tuple[int, ...]:
    """``revealed_groups`` that ``env``'s cameras do not see."""
    cams = env.cameras
    if cams is None:
        return ()
    return tuple(g for g in revealed_groups(conditions, env.mj_model) if not cams.geomgroup[g])


def env_for(conditions: Suite | Sequence[Condition], env: BatchEnv) -> Any:
    """``env``, or a shallow copy of it whose cameras also see the spare geoms and draw
    the textures that the conditions (a suite's, or a list) put in view.

    Spare geoms sit in ``render.SPARE_GROUP``, which an env's cameras hide so that
    nominal renders cast no rays at them (``mjx.ray`` filters groups statically), and
    the cameras draw every geom flat so that nominal renders skip the texture maths
    (``render.Cameras.textures``); evaluating conditions that place spares or texture
    geoms needs this env. ``env`` itself is unchanged.
    """
    conditions = conditions.conditions if isinstance(conditions, Suite) else conditions
    hidden = hidden_groups(conditions, env)
    flat = textures_hidden(conditions, env)
    if not hidden and not flat:
        return env
    shown = copy.copy(env)
    cameras = render_lib.show_groups(env.cameras, hidden) if hidden else env.cameras
    shown.cameras = render_lib.show_textures(cameras) if flat else cameras
    return shown


def check_env_shows(suite: Suite, env: BatchEnv) -> None:
    """ValueError when ``env``'s cameras hide geoms, or draw flat the textures, that the
    suite's conditions show."""
    hidden = hidden_groups(suite.conditions, env)
    if hidden:
        raise ValueError(
            f"suite {suite.name!r} places spare geoms of group(s) {list(hidden)}, which the "
            "env's cameras hide: evaluate it on suites.env_for(suite, env)"
        )
    if textures_hidden(suite.conditions, env):
        raise ValueError(
            f"suite {suite.name!r} textures geoms, which the env's cameras draw flat: "
            "evaluate it on suites.env_for(suite, env)"
        )


def grid(variations: Sequence[Condition], masks: Sequence[Condition]) -> tuple[Condition, ...]:
    """Every variation crossed with every mask condition: factors of the first, masks
    of the second, names ``"<variation> x <mask>"`` (the nominal mask keeps the name)."""
    out = []
    for v, m in itertools.product(variations, masks):
        plain = m.mask is None or min(m.mask) == 1.0
        out.append(
            Condition(
                name=v.name if plain else f"{v.name} x {m.name}",
                label=v.label if plain else f"{v.label}, {m.label}",
                factors=v.factors + m.factors,
                physics=v.physics + m.physics,
                mask=m.mask,
                noise_scale=m.noise_scale,
                axis=m.axis,
                level=m.level,
            )
        )
    return tuple(out)


# -- what the suites need from the env ---------------------------------------------------


def geom_ids(env: BatchEnv, task: str, role: str) -> tuple[int, ...]:
    """Ids of the task's geoms playing ``role`` (``TASK_GEOMS``) in ``env.mj_model``."""
    if task not in TASK_GEOMS:
        raise ValueError(f"no geom roles for task {task!r}; tasks: {sorted(TASK_GEOMS)}")
    roles = TASK_GEOMS[task]
    if role not in roles:
        raise ValueError(f"unknown geom role {role!r}; roles: {sorted(roles)}")
    return _name_ids(env, roles[role], f"{task} (TASK_GEOMS[{task!r}][{role!r}])")


def _name_ids(env: BatchEnv, names: Sequence[str], where: str) -> tuple[int, ...]:
    """Ids of the geoms ``names`` in ``env.mj_model``; ValueError naming ``where`` the
    names came from when one is missing."""
    ids = []
    for name in names:
        gid = mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if gid < 0:
            raise ValueError(f"no geom {name!r} in the scene: {where}")
        ids.append(int(gid))
    return tuple(ids)


def camera_index(env: BatchEnv, name: str) -> int:
    """Index of camera ``name`` in the env's observation order."""
    names = list(env.camera_names)
    if name not in names:
        raise ValueError(f"camera {name!r} not among the env's cameras {names}")
    return names.index(name)


def _mask(env: BatchEnv, reliability: dict[str, float]) -> tuple[float, ...]:
    return tuple(float(reliability.get(c, 1.0)) for c in env.camera_names)


def nominal() -> Condition:
    return Condition("nominal", "Nominal")


def task_of(env: BatchEnv) -> str:
    """The registry name of the env's task: ``env.task.name`` for a tabletop env,
    ``"pusht"`` for Push-T, else the env's class name."""
    if isinstance(env, Tabletop):
        return env.task.name
    if isinstance(env, PushT):
        return "pusht"
    return type(env).__name__


def _require_pusht(env: BatchEnv, suite: str) -> None:
    if not isinstance(env, PushT):
        raise ValueError(
            f"suite {suite!r} is for Push-T, not {task_of(env)!r}; the tabletop tasks' "
            f"suites: {', '.join(TABLETOP_SUITES)}"
        )


def _tabletop_task(env: BatchEnv, suite: str) -> str:
    """The env's tabletop task, checked to have geom roles (ValueError otherwise)."""
    if not isinstance(env, Tabletop):
        raise ValueError(
            f"suite {suite!r} is for the tabletop tasks ({', '.join(sorted(tabletop_tasks.TASKS))}), "
            f"not {task_of(env)!r}; its suites: "
            f"{', '.join(n for n in names() if n not in TABLETOP_SUITES)}"
        )
    task = env.task.name
    if task not in TASK_GEOMS or task not in TABLE_REGIONS:
        known = sorted(set(TASK_GEOMS) & set(TABLE_REGIONS) - {"pusht"})
        raise ValueError(
            f"suite {suite!r}: tabletop task {task!r} has no geom roles; give its task class "
            f"colosseum_parts and colosseum_distractors (envs.tabletop.tasks.Task) "
            f"(tasks with roles: {', '.join(known)})"
        )
    return task


# -- suite builders ----------------------------------------------------------------------


def pusht_ood(env: BatchEnv) -> Suite:
    """Nominal + the DINOv2-DP OOD conditions on Push-T."""
    _require_pusht(env, "pusht-ood")
    block, mj = geom_ids(env, "pusht", "object"), env.mj_model
    scene, tool = camera_index(env, "scene"), camera_index(env, "tool")
    lowered = perturb.parent_offset_to_camera(mj, "scene", (0.0, 0.0, -0.09))
    closer = perturb.parent_offset_to_camera(mj, "tool", (0.0, 0.0, -0.10))
    # "All TCP axes rotated by +5 deg": intrinsic x-y-z Euler angles of the tool body,
    # about the TCP (the tool tip, the tool body's origin); the bar-mounted camera swings.
    turn = perturb.euler_to_rotvec(np.deg2rad([5.0, 5.0, 5.0]), "XYZ")
    turn_pos, turn_rot = perturb.mount_rotation_to_camera(mj, "tool", turn)
    conditions = (
        nominal(),
        Condition(
            "object-colour-moderate",
            "Moderate colour alteration",
            (perturb.FixedColour(block, MODERATE_OBJECT_RGB),),
        ),
        Condition(
            "object-colour-drastic",
            "Drastic colour alteration",
            (perturb.FixedColour(block, DRASTIC_OBJECT_RGB),),
        ),
        Condition(
            "scene-camera-lowered",
            "Scene camera lowered 9 cm",
            (perturb.CameraOffset(scene, tuple(lowered.tolist())),),
        ),
        Condition(
            "tool-camera-closer",
            "Tool camera 10 cm closer",
            (perturb.CameraOffset(tool, tuple(closer.tolist())),),
        ),
        Condition(
            "tool-camera-rotated",
            "Tool camera rotated 5 deg",
            (perturb.CameraOffset(tool, tuple(turn_pos.tolist()), tuple(turn_rot.tolist())),),
        ),
    )
    return Suite("pusht-ood", "pusht", "DINOv2-DP OOD tests (colour, viewpoint)", conditions)


def _drop_conditions(env: BatchEnv) -> tuple[Condition, ...]:
    """Each camera dropped, then all of them (DisDP Tables 3-4)."""
    cams = list(env.camera_names)
    out = [Condition(f"mask:{c}", f"{c} dropped", mask=_mask(env, {c: 0.0})) for c in cams]
    if len(cams) > 1:
        everything = {c: 0.0 for c in cams}
        out.append(Condition(f"mask:{'+'.join(cams)}", "all dropped", mask=_mask(env, everything)))
    return tuple(out)


def pusht_camera_mask(env: BatchEnv) -> Suite:
    """Nominal, each camera dropped, all dropped."""
    _require_pusht(env, "pusht-camera-mask")
    conditions = (nominal(),) + _drop_conditions(env)
    return Suite("pusht-camera-mask", "pusht", "camera dropout (M = 0)", conditions)


def _noise_conditions(
    env: BatchEnv, groups: Sequence[str | Sequence[str]], columns: bool = False
) -> tuple[Condition, ...]:
    """Each group of cameras (a name, or several noisy together) at every reliability of
    ``NOISE_LEVELS``: the noise plot's curves, one per group, abscissa 1 - M. With
    ``columns`` a label also names the cameras by index, as DisDP's tables do."""
    order = list(env.camera_names)
    out = []
    for group in groups:
        cams = (group,) if isinstance(group, str) else tuple(group)
        key = "+".join(cams)
        label = f"{' + '.join(cams)} noisy"
        if columns:
            label += f" ({''.join(str(order.index(c)) for c in cams)})"
        for m in NOISE_LEVELS:
            out.append(
                Condition(
                    f"noise:{key}@{m:.2f}",
                    f"{label}, M = {m:.2f}",
                    mask=_mask(env, dict.fromkeys(cams, m)),
                    axis=key,
                    level=round(1.0 - m, 6),
                )
            )
    return tuple(out)


def pusht_camera_noise(env: BatchEnv) -> Suite:
    """Nominal and every camera at each reliability of ``NOISE_LEVELS``."""
    _require_pusht(env, "pusht-camera-noise")
    conditions = (nominal(),) + _noise_conditions(env, env.camera_names)
    return Suite("pusht-camera-noise", "pusht", "camera noise (0 < M < 1)", conditions)


def _parts_colour(env: BatchEnv, task: str, role: str) -> perturb.PaletteColour | None:
    """The Colosseum's object colour of ``role`` ("object" or "receiver"): one palette
    draw per target shape (``COLOSSEUM_PARTS``); a task without parts draws one colour
    for the role's geoms; None when the task has no such role."""
    parts = COLOSSEUM_PARTS.get(task, {}).get(role)
    if parts:
        ids = _name_ids(env, _flat(parts), f"{task}'s colosseum_parts[{role!r}]")
        index = tuple(i for i, part in enumerate(parts) for _ in part)
        return perturb.PaletteColour(ids, parts=index)
    if role == "receiver":
        return None
    return perturb.PaletteColour(geom_ids(env, task, role))


def _kept_clear(env: BatchEnv, task: str, spares: tuple[int, ...]) -> tuple[int, ...]:
    """Geoms the distractors keep clear of: every visible geom of the task's scene that
    is not the table, the room, the robot or a spare (its objects, receivers, targets
    and fixtures), where the episode starts them (RLBench's spawn collision check)."""
    mj = env.mj_model
    skip = set(spares) | set(geom_ids(env, task, "table"))
    if isinstance(env, Tabletop):
        skip |= set(_name_ids(env, tabletop_scene.ROOM_GEOMS, "the tabletop room"))
    robot_root = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, "panda_link0")
    out = []
    for g in range(mj.ngeom):
        root = mj.body_rootid[mj.geom_bodyid[g]]
        if g in skip or mj.geom_rbound[g] <= 0 or (robot_root >= 0 and root == robot_root):
            continue
        if mj.geom_group[g] == render_lib.SPARE_GROUP or mj.geom_rgba[g][3] == 0:
            continue  # hidden geoms (hulls, spares) are not seen, so cannot be overlapped
        out.append(g)
    return tuple(out)


def _role_bodies(env: BatchEnv, task: str, roles: Sequence[str]) -> tuple[int, ...]:
    """The bodies of the roles' geoms (``COLOSSEUM_PARTS``), in order, once each."""
    parts = COLOSSEUM_PARTS.get(task, {})
    geoms = _flat(tuple(p for role in roles for p in parts.get(role, ())))
    if not geoms:
        raise ValueError(f"{task}'s colosseum_physics names roles {list(roles)} without parts")
    ids = _name_ids(env, geoms, f"{task}'s colosseum_parts")
    return tuple(dict.fromkeys(int(env.mj_model.geom_bodyid[g]) for g in ids))


def _physical_factor(env: BatchEnv, task: str, factor: str, entry: tuple[Any, ...]) -> Any:
    """One entry (roles, low, high, same) of a task's ``colosseum_physics[factor]`` as
    a factor of ``mjxrobust.physics`` on the roles' bodies (friction: on all their geoms)."""
    roles, low, high, same = entry
    mj, bodies = env.mj_model, _role_bodies(env, task, roles)
    if factor in ("object-size", "receiver-size"):
        return physics_lib.ObjectSize.make(mj, bodies, low, high, same=same)
    if factor == "object-mass":
        return physics_lib.ObjectMass.make(mj, bodies, low, high, same=same)
    if factor == "object-friction":
        targets = tuple(tuple(int(g) for g in np.flatnonzero(mj.geom_bodyid == b)) for b in bodies)
        return physics_lib.ObjectFriction(targets, low, high, same=same)
    raise ValueError(f"{task}'s colosseum_physics: unknown factor {factor!r}; "
                     f"factors: {', '.join(PHYSICS_FACTORS)}")  # fmt: skip


def physics_conditions(env: BatchEnv, task: str) -> tuple[Condition, ...]:
    """The physical factors of the task's Colosseum config (``COLOSSEUM_PHYSICS``), one
    condition each, in ``PHYSICS_FACTORS`` order, the config's ranges as its task declares
    them; none for a task whose config lists none."""
    declared = COLOSSEUM_PHYSICS.get(task, {})
    unknown = sorted(set(declared) - set(PHYSICS_FACTORS))
    if unknown:
        raise ValueError(f"{task}'s colosseum_physics: unknown factors {unknown}; "
                         f"factors: {', '.join(PHYSICS_FACTORS)}")  # fmt: skip
    out = []
    for name, (label, _) in PHYSICS_FACTORS.items():
        if name in declared:
            factors = tuple(_physical_factor(env, task, name, e) for e in declared[name])
            out.append(Condition(name, label, physics=factors))
    return tuple(out)


def colosseum_variations(env: BatchEnv, task: str, receiver: bool = False) -> tuple[Condition, ...]:
    """No variation + The Colosseum's factors, with its distributions (``perturb``).

    Object colour recolours the manipulated object, each of its parts its own colour;
    with ``receiver``, receiver colour (The Colosseum's ``recv_obj_color``, for the
    tasks whose configs have one) the receiving object likewise (``COLOSSEUM_PARTS``).
    Without it these are DisDP's seven factors (its Fig. 3). Camera pose moves the
    fixed cameras only (The Colosseum leaves the wrist camera alone); its world-frame
    position delta is mapped into each camera's frame. Distractors (the task's spare
    geoms, recoloured and placed on ``TABLE_REGIONS[task]``, as many as the task's
    config spawns, 5 cm apart and clear of the task's objects) are left out when the
    task has no spare geoms. Background texture: one texture on the walls.
    """
    table = geom_ids(env, task, "table")
    mj = env.mj_model
    fixed = [
        c
        for c in env.camera_names
        if mj.cam_bodyid[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_CAMERA, c)] == 0
    ]
    pose = perturb.CameraPose(
        tuple(camera_index(env, c) for c in fixed),
        world_to_camera=tuple(perturb.camera_rest_rotation(mj, c).tolist() for c in fixed),
    )
    out = [
        Condition("no-variation", "No variation"),
        Condition(
            "background-texture",
            "Background texture",
            (perturb.BackgroundTexture(geom_ids(env, task, "background")),),
        ),
        Condition("camera-pose", "Camera pose", (pose,)),
        Condition("light-colour", "Light colour", (perturb.LightColour(),)),
        Condition("object-colour", "Object colour", (_parts_colour(env, task, "object"),)),
        Condition("table-colour", "Table colour", (perturb.UniformColour(table),)),
        Condition("table-texture", "Table texture", (perturb.ProceduralTexture(table),)),
    ]
    receiver = _parts_colour(env, task, "receiver") if receiver else None
    if receiver is not None:
        out.insert(5, Condition("receiver-colour", "Receiver colour", (receiver,)))
    spares = geom_ids(env, task, "distractors")
    if spares:
        if task not in TABLE_REGIONS:
            raise ValueError(f"{task} has distractor geoms but no TABLE_REGIONS entry")
        parked, rest = perturb.distractor_placement(mj, spares)
        avoid = _kept_clear(env, task, spares)
        factor = perturb.Distractors(
            spares,
            parked=parked,
            rest_height=rest,
            region=TABLE_REGIONS[task],
            count=COLOSSEUM_DISTRACTORS.get(task, 0),
            min_distance=DISTRACTOR_MIN_DISTANCE,
            radius=tuple(float(mj.geom_rbound[g]) for g in spares),
            avoid=avoid,
            avoid_radius=tuple(float(mj.geom_rbound[g]) for g in avoid),
        )
        out.insert(3, Condition("distractors", "Distractors", (factor,)))
    return tuple(out)


def pusht_colosseum(env: BatchEnv) -> Suite:
    """No variation + The Colosseum's factors that Push-T can show."""
    _require_pusht(env, "pusht-colosseum")
    conditions = colosseum_variations(env, "pusht")
    return Suite("pusht-colosseum", "pusht", "The Colosseum's variation factors", conditions)


def pusht_colosseum_mask(env: BatchEnv) -> Suite:
    """Those variations x {all cameras, each camera dropped} (DisDP Fig. 3)."""
    _require_pusht(env, "pusht-colosseum-mask")
    masks = (nominal(),) + _drop_conditions(env)[:-1]  # each single camera dropped
    conditions = grid(colosseum_variations(env, "pusht"), masks)
    return Suite("pusht-colosseum-mask", "pusht", "Colosseum variations x dropout", conditions)


# -- tabletop (The Colosseum's tasks) ------------------------------------------------


def _require_disdp_cameras(env: BatchEnv, suite: str) -> None:
    missing = [c for c in DISDP_CAMERAS if c not in env.camera_names]
    if missing:
        hint = ""
        if _is_libero(env):
            hint = " (a LIBERO task: use libero-mask)"
        elif _is_boxplace(env):
            hint = " (a box pick-and-place stand-in: use boxplace-mask)"
        raise ValueError(
            f"suite {suite!r} needs DisDP's cameras {list(DISDP_CAMERAS)}; the env renders "
            f"{list(env.camera_names)}{hint}"
        )


def _is_libero(env: BatchEnv) -> bool:
    """Whether the env runs one of LIBERO's own tasks (``envs.tabletop.libero_scene``)."""
    return isinstance(env, Tabletop) and isinstance(env.task, tabletop_libero_scene.LiberoTask)


def _is_boxplace(env: BatchEnv) -> bool:
    """Whether the env runs a box pick-and-place stand-in (``envs.tabletop.boxplace``)."""
    return isinstance(env, Tabletop) and isinstance(env.task, tabletop_boxplace.PickPlace)


def _colosseum_masks(env: BatchEnv) -> tuple[Condition, ...]:
    """DisDP Table 3's dropouts: cameras 0, 1, 2, 3 singly, then the pairs 01 and 12.
    A column names the cameras masked (M = 0); the others stay reliable."""
    cams = DISDP_CAMERAS
    drops = [(i,) for i in range(len(cams))] + list(COLOSSEUM_MASK_PAIRS)
    out = []
    for idx in drops:
        dropped = [cams[i] for i in idx]
        column = "".join(str(i) for i in idx)
        out.append(
            Condition(
                f"mask:{'+'.join(dropped)}",
                f"{' + '.join(dropped)} dropped ({column})",
                mask=_mask(env, {c: 0.0 for c in dropped}),
            )
        )
    return tuple(out)


def colosseum_noise(env: BatchEnv) -> Suite:
    """Nominal + each of DisDP's four cameras, then the pairs 01 and 12, noisy at M in
    ``NOISE_LEVELS`` (the rows of Table 2)."""
    task = _tabletop_task(env, "colosseum-noise")
    _require_disdp_cameras(env, "colosseum-noise")
    pairs = [tuple(DISDP_CAMERAS[i] for i in p) for p in COLOSSEUM_MASK_PAIRS]
    groups = [*DISDP_CAMERAS, *pairs]
    conditions = (nominal(),) + _noise_conditions(env, groups, columns=True)
    return Suite("colosseum-noise", task, "camera noise (0 < M < 1), DisDP Table 2", conditions)


def colosseum_mask(env: BatchEnv) -> Suite:
    """Nominal + cameras 0, 1, 2, 3 and the pairs 01, 12 dropped (DisDP Table 3)."""
    task = _tabletop_task(env, "colosseum-mask")
    _require_disdp_cameras(env, "colosseum-mask")
    conditions = (nominal(),) + _colosseum_masks(env)
    return Suite("colosseum-mask", task, "camera dropout (M = 0), DisDP Table 3", conditions)


def colosseum_variations_suite(env: BatchEnv) -> Suite:
    """No variation + The Colosseum's 7 factors, x {all cameras, DisDP Table 3's
    dropouts}: 8 x 7 conditions (DisDP Sec. 4.2 RQ4, Fig. 3)."""
    task = _tabletop_task(env, "colosseum-variations")
    _require_disdp_cameras(env, "colosseum-variations")
    conditions = grid(colosseum_variations(env, task), (nominal(),) + _colosseum_masks(env))
    return Suite("colosseum-variations", task, "The Colosseum's variations x dropout", conditions)


def colosseum_factors(env: BatchEnv) -> Suite:
    """No variation + The Colosseum's factors of the task's own config, all cameras on:
    DisDP's seven, where the config recolours a receiving object receiver colour, and
    its physical factors (``physics_conditions``)."""
    task = _tabletop_task(env, "colosseum-factors")
    _require_disdp_cameras(env, "colosseum-factors")
    conditions = colosseum_variations(env, task, receiver=True) + physics_conditions(env, task)
    return Suite("colosseum-factors", task, "The Colosseum's factors of the task", conditions)


# The task families seen through LIBERO's two cameras: (test of an env, what it holds,
# its camera-dropout suite).
TWO_CAMERA_FAMILIES: dict[str, tuple[Callable[[BatchEnv], bool], str, str]] = {
    "libero": (_is_libero, "LIBERO's tasks (libero-object-00 .. libero-goal-09)", "libero-mask"),
    "boxplace": (_is_boxplace, "the box pick-and-place stand-ins (boxplace_*)", "boxplace-mask"),
}


def _libero_masks(env: BatchEnv) -> tuple[Condition, ...]:
    """Camera 0 (agent view) dropped, then camera 1 (eye-in-hand) (M = 0): DisDP Table 4's
    columns 0 and 1."""
    labels = ("agent view", "eye-in-hand")
    return tuple(
        Condition(f"mask:{c}", f"{label} dropped ({i})", mask=_mask(env, {c: 0.0}))
        for i, (c, label) in enumerate(zip(env.camera_names, labels, strict=True))
    )


def _two_camera_task(env: BatchEnv, suite: str, family: str) -> str:
    """The env's task, checked to be of ``family`` (``TWO_CAMERA_FAMILIES``) and seen
    through LIBERO's two cameras (ValueError otherwise, naming the suite for what the
    env runs)."""
    task = _tabletop_task(env, suite)
    is_mine, what, _ = TWO_CAMERA_FAMILIES[family]
    if not is_mine(env):
        hint = "".join(
            f"; {task} is one of {w}: use {mask}"
            for f, (is_f, w, mask) in TWO_CAMERA_FAMILIES.items()
            if f != family and is_f(env)
        )
        raise ValueError(f"suite {suite!r} is for {what}, not {task!r}{hint}")
    if tuple(env.camera_names) != tabletop_libero_scene.CAMERAS:
        raise ValueError(
            f"suite {suite!r} needs the LIBERO cameras {list(tabletop_libero_scene.CAMERAS)} "
            f"(agent view, eye-in-hand), the env renders {list(env.camera_names)}"
        )
    return task


def libero_task_suite(name: str) -> Callable[[BatchEnv], Suite]:
    """The builder of suite ``name`` (``libero-spatial``, ``libero-object``,
    ``libero-goal``): one condition, every camera reliable, for each of the LIBERO suite's
    ten tasks (``LIBERO_SUITE_TASKS``; a multi-task run over them is reported per task
    and as their mean, DisDP Table 1's cell)."""
    members = LIBERO_SUITE_TASKS[name]

    def build(env: BatchEnv) -> Suite:
        task = _two_camera_task(env, name, "libero")
        if task not in members:
            raise ValueError(
                f"suite {name!r} is for {name}'s ten tasks ({members[0]} .. {members[-1]}), "
                f"not {task!r}; libero-mask takes any LIBERO task"
            )
        title = f"LIBERO-{name.removeprefix('libero-').capitalize()}"
        return Suite(name, task, f"{title}, cameras reliable (DisDP Table 1)", (nominal(),))

    return build


def libero_mask(env: BatchEnv) -> Suite:
    """Nominal + camera 0 (agent view) dropped + camera 1 (eye-in-hand) dropped (M = 0),
    for any of LIBERO's 30 tasks (DisDP Table 4's rows of one suite: None, 0, 1)."""
    task = _two_camera_task(env, "libero-mask", "libero")
    conditions = (nominal(),) + _libero_masks(env)
    return Suite("libero-mask", task, "camera dropout (M = 0), DisDP Table 4", conditions)


def boxplace_mask(env: BatchEnv) -> Suite:
    """``libero-mask``'s conditions on a box pick-and-place stand-in."""
    task = _two_camera_task(env, "boxplace-mask", "boxplace")
    conditions = (nominal(),) + _libero_masks(env)
    return Suite("boxplace-mask", task, "camera dropout (M = 0), LIBERO cameras", conditions)


def boxplace_variations(env: BatchEnv) -> Suite:
    """No variation + The Colosseum's 7 factors, x {both cameras, each dropped}: 8 x 3
    conditions on a box pick-and-place stand-in."""
    task = _two_camera_task(env, "boxplace-variations", "boxplace")
    conditions = grid(colosseum_variations(env, task), (nominal(),) + _libero_masks(env))
    return Suite("boxplace-variations", task, "The Colosseum's variations x dropout", conditions)


TABLETOP_SUITES: dict[str, Callable[[BatchEnv], Suite]] = {
    "colosseum-noise": colosseum_noise,
    "colosseum-mask": colosseum_mask,
    "colosseum-variations": colosseum_variations_suite,
    "colosseum-factors": colosseum_factors,
    **{name: libero_task_suite(name) for name in LIBERO_SUITE_TASKS},
    "libero-mask": libero_mask,
    "boxplace-mask": boxplace_mask,
    "boxplace-variations": boxplace_variations,
}

SUITES: dict[str, Callable[[BatchEnv], Suite]] = {
    "pusht-ood": pusht_ood,
    "pusht-camera-mask": pusht_camera_mask,
    "pusht-camera-noise": pusht_camera_noise,
    "pusht-colosseum": pusht_colosseum,
    "pusht-colosseum-mask": pusht_colosseum_mask,
    **TABLETOP_SUITES,
}


def names() -> list[str]:
    """Registered suite names."""
    return sorted(SUITES)


def suite_tasks(name: str) -> tuple[str, ...] | None:
    """The tasks whose mean suite ``name`` reports (a LIBERO suite's ten), or None for a
    suite of any task."""
    return LIBERO_SUITE_TASKS.get(name)


def default_episodes(name: str) -> int:
    """Episodes per seed and condition that suite ``name`` is evaluated on unless told
    otherwise: DisDP's 25 rollouts for the LIBERO suites (Sec. 4.2, with 3 seeds),
    ``DEFAULT_EPISODES`` for the others."""
    libero = name in LIBERO_SUITE_TASKS or name == "libero-mask"
    return LIBERO_EPISODES if libero else DEFAULT_EPISODES


def make_suite(name: str, env: BatchEnv) -> Suite:
    """Builds suite ``name`` for ``env``; ValueError listing the suites for an unknown one."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; suites: {', '.join(names())}")
    return SUITES[name](env)
