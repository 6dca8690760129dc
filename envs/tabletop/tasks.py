"""Tabletop tasks: the objects a task adds to the scene, its layout randomisation and success.

A task is a frozen dataclass implementing ``Task``; the env (``envs.tabletop.env``)
asks it for (1) MJCF fragments of its objects, (2) a random layout per episode
and the joint positions that realise it, (3) the pose of the object it moves, the
target pose and success, all read from the task's part of ``qpos``, and (4) a
language instruction, in the way RLBench tasks define ``init_episode``
(randomised placement, the variation's description strings) and ``success``
conditions (James et al., RA-L 2020).

Every object of a task lives in ``qpos`` (free joints for loose objects, hinge or
slide joints for articulated parts and for randomly placed fixed ones), after the
robot's 9 joints: the task's own coordinates are ``q = qpos[robot.NQ:]`` in the
order its ``body_xml`` declares the joints, so stored states re-render exactly.

``SlideBlockToTarget`` is RLBench's ``slide_block_to_target`` as The Colosseum
uses it (``slide_block_to_color_target``; Pumacay et al., 2024): a cube on the
table is pushed, not grasped, until its centre lies inside a coloured square
target patch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.tabletop import boxplace, libero_scene, robot
from envs.tabletop.basketball import BasketballInHoop
from envs.tabletop.box import CloseBox
from envs.tabletop.drag import ReachAndDrag
from envs.tabletop.drawer import OpenDrawer
from envs.tabletop.geometry import (
    check_bounds,
    check_placement,
    place_layout,
    yaw_of_quat,
    yaw_quat,
)
from envs.tabletop.hanger import MoveHanger
from envs.tabletop.hockey import Hockey
from envs.tabletop.laptop import CloseLaptopLid
from envs.tabletop.meat import MeatOnGrill
from envs.tabletop.scoop import ScoopWithSpatula

BLOCK = "block"  # body (with a free joint of the same name) of the pushed cube
TARGET = "target"  # body of the target patch, on slide joints TARGET_JOINTS
# The target patch rides two slide joints (x, y) so that ``qpos`` holds the whole
# scene (a mocap body's pose is not in ``qpos``). Nothing pushes it: it has no
# collision and gravity is normal to both joints.
TARGET_JOINTS = ("target_x", "target_y")


class Task(Protocol):
    """What the tabletop env needs of a task (``SlideBlockToTarget`` is one).

    ``q`` is the task's part of ``qpos`` (module doc) and ``nq`` its length. Poses
    are (x, y, z, yaw) [4] in the world frame, metres and radians; ``object_pose``
    is the object the task moves, ``target_pose`` where it should go (the STL
    metrics follow the pair). Optional: ``cameras`` (the env's default camera list),
    ``solver_iterations`` (``env.build_mj_model``), and RLBench's grasp conditions,
    which the env adds to ``success`` from the gripper's contacts
    (``envs.tabletop.grasp``): ``must_hold`` (body names grasped at success,
    ``GraspedCondition``) and ``must_release`` (graspable bodies none of which may be
    grasped, ``NothingGrasped``). A task with RLBench's variations
    (``envs.tabletop.variation``) has ``num_variations``, ``variation_names``, a
    ``variation`` field (-1 drawn per episode), ``index(q)`` (the episode's variation,
    kept in ``q``), ``instructions(k)`` (variation ``k``'s paraphrases) and, when its look
    depends on the variation, ``episode_look(mj_model, q, render_variation)``. A task of
    The Colosseum declares its factors' targets: ``colosseum_parts`` (its config's
    ``manip_obj_color`` / ``recv_obj_color`` shapes as our geom names, per role "object"
    / "receiver") and ``colosseum_distractors`` (its distractor count), and where its
    config lists object size, friction or mass, ``colosseum_physics`` (factor -> entries
    of roles, range and shared draw), ``colosseum_physics_left_out`` (factor -> why not)
    and ``size_fields`` (success constants that follow an object's size: field -> geom,
    ``envs.tabletop.env``); ``lab.suites`` derives the factor suites from them. The
    Colosseum's tasks draw their start state as RLBench places a task, the fixed layout
    moved and turned as a whole within the task's ``base_rotation_bounds``
    (``geometry.place_layout``; ``placement`` selects the earlier independent draws where
    a task has several pieces).
    """

    name: ClassVar[str]
    nq: ClassVar[int]

    @property
    def instruction(self) -> str: ...

    def validate(self) -> None: ...

    def asset_xml(self) -> str: ...

    def body_xml(self) -> str: ...

    def sample_layout(self, key: jax.Array) -> Any: ...

    def layout_qpos(self, layout: Any) -> jax.Array: ...

    def object_pose(self, q: jax.Array) -> jax.Array: ...

    def target_pose(self, q: jax.Array) -> jax.Array: ...

    def success(self, q: jax.Array) -> jax.Array: ...

    def reward(self, success: jax.Array) -> jax.Array: ...


@struct.dataclass
class Layout:
    """One episode's object placement.

    Attributes:
      block_pose: [4] float32 block (x, y, z, yaw), world frame, metres / radians.
      target_pos: [3] float32 centre of the target patch on the table.
    """

    block_pose: jax.Array
    target_pos: jax.Array


@dataclasses.dataclass(frozen=True)
class SlideBlockToTarget:
    """Push a block into a square target patch.

    Attributes:
      block_half: half side of the cube, metres (RLBench's block is about 5 cm).
      block_mass: cube mass, kg.
      block_friction: sliding friction of the cube (against the table, 0.5:
        MuJoCo takes the larger of the two geoms' coefficients).
      target_half: half side of the square target patch, metres; success is the
        block centre inside it.
      region_x: (min, max) world x of the block and target centres, metres.
      region_y: (min, max) world y of the block and target centres, metres.
      min_distance: smallest initial block-to-target distance, metres (no episode
        starts solved: it is above ``target_half * sqrt(2)``).
      max_distance: largest initial block-to-target distance, metres.
      max_block_yaw: initial block yaw ~ U(-max_block_yaw, max_block_yaw), radians.
      block_rgb: cube colour.
      target_rgb: target colour (The Colosseum's default green).
      placement: "whole" (RLBench's: the fixed layout, block at ``-spacing / 2`` and
        target at ``+spacing / 2`` along the base's x, placed and turned as one,
        ``geometry.place_layout``) or "independent" (the earlier sampler: block and
        target drawn on their own in ``region_x`` x ``region_y``, the block's yaw
        within ``max_block_yaw``).
      spacing: block-to-target distance of the fixed layout, metres.
      base_region_x, base_region_y: (min, max) world x / y of the layout's base (the
        midpoint of block and target), metres.
      base_yaw: (min, max) base yaw, radians (RLBench's default ``base_rotation_bounds``
        +-pi: ``slide_block_to_target.py`` does not narrow it).
    """

    block_half: float = 0.025
    block_mass: float = 0.1
    block_friction: float = 0.4
    target_half: float = 0.05
    region_x: tuple[float, float] = (-0.08, 0.18)
    region_y: tuple[float, float] = (-0.18, 0.18)
    min_distance: float = 0.1
    max_distance: float = 0.22
    max_block_yaw: float = float(np.pi / 4)
    block_rgb: tuple[float, float, float] = (0.85, 0.15, 0.12)
    target_rgb: tuple[float, float, float] = (0.15, 0.7, 0.2)
    placement: str = "whole"
    spacing: float = 0.16
    base_region_x: tuple[float, float] = (0.0, 0.1)
    base_region_y: tuple[float, float] = (-0.1, 0.1)
    base_yaw: tuple[float, float] = (-float(np.pi), float(np.pi))

    name: ClassVar[str] = "slide_block_to_target"
    # The Colosseum's object colour targets
    # (colosseum/assets/configs/slide_block_to_target.yaml, manip_obj_color /
    # recv_obj_color: block), one tuple of our geoms per target shape, and its distractor
    # count (num_objects over its spawn boundaries).
    colosseum_parts: ClassVar[dict[str, tuple[tuple[str, ...], ...]]] = {"object": ((BLOCK,),)}
    colosseum_distractors: ClassVar[int] = 2
    # The Colosseum's physical factors of colosseum/assets/configs/slide_block_to_target.yaml: factor ->
    # entries (roles of colosseum_parts, low, high, same draw), lab.suites COLOSSEUM_PHYSICS.
    # (its object_size entry is commented out there).
    colosseum_physics: ClassVar[
        dict[str, tuple[tuple[tuple[str, ...], float, float, bool], ...]]
    ] = {
        "object-friction": ((("object",), 0.75, 1.0, True),),
        "object-mass": ((("object",), 1.0, 15.0, False),),
    }
    nq: ClassVar[int] = 9  # block free joint [7], target x and y
    num_candidates: ClassVar[int] = (
        16  # target draws per episode; the first at a valid distance is kept
    )

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        for label, (lo, hi) in (("region_x", self.region_x), ("region_y", self.region_y)):
            if not lo < hi:
                raise ValueError(f"{label} must be (min, max) with min < max, got {(lo, hi)}")
        if not 0.01 <= self.block_half <= 0.05:
            raise ValueError(f"block_half must be in [0.01, 0.05] m, got {self.block_half}")
        if self.block_mass <= 0.0 or self.block_friction <= 0.0:
            raise ValueError("block_mass and block_friction must be positive")
        if self.target_half <= 0.0:
            raise ValueError(f"target_half must be positive, got {self.target_half}")
        if not self.target_half * np.sqrt(2.0) < self.min_distance < self.max_distance:
            raise ValueError(
                "need target_half * sqrt(2) < min_distance < max_distance (so no episode "
                f"starts solved), got {self.target_half}, {self.min_distance}, {self.max_distance}"
            )
        span = np.hypot(np.diff(self.region_x)[0], np.diff(self.region_y)[0])
        if self.min_distance >= span:
            raise ValueError(f"min_distance {self.min_distance} does not fit the region")
        check_placement(self.placement, self.name)
        for label, (lo, hi) in (
            ("base_region_x", self.base_region_x),
            ("base_region_y", self.base_region_y),
        ):
            if not lo <= hi:
                raise ValueError(f"{label} must be (min, max) with min <= max, got {(lo, hi)}")
        check_bounds("base_yaw", self.base_yaw)
        if not self.target_half * np.sqrt(2.0) < self.spacing:
            raise ValueError(
                f"spacing must exceed target_half * sqrt(2) (so no episode starts solved), "
                f"got {self.spacing}"
            )

    @property
    def instruction(self) -> str:
        """The language goal, RLBench's ``slide_block_to_target`` description."""
        return "slide the block to target"

    def asset_xml(self) -> str:
        """``<material>`` elements of the task's objects."""
        return (
            f'<material name="block" rgba="{robot.fmt(*self.block_rgb)} 1"/>\n'
            f'<material name="target" rgba="{robot.fmt(*self.target_rgb)} 1"/>'
        )

    def body_xml(self) -> str:
        """The block (free body, colliding) and the target (visual only, on slide joints
        ``TARGET_JOINTS`` from the table origin, so ``qpos`` holds its position)."""
        h = self.block_half
        return f"""
<body name="{BLOCK}" pos="0 0 {h:.6g}">
  <freejoint name="{BLOCK}"/>
  <geom name="{BLOCK}" type="box" size="{robot.fmt(h, h, h)}" mass="{self.block_mass:.6g}"
        contype="1" conaffinity="1" group="0" condim="3"
        friction="{self.block_friction:.6g} 0.005 0.0001" material="block"/>
</body>
<body name="{TARGET}" pos="0 0 0">
  <joint name="{TARGET_JOINTS[0]}" type="slide" axis="1 0 0" limited="false"/>
  <joint name="{TARGET_JOINTS[1]}" type="slide" axis="0 1 0" limited="false"/>
  <geom name="{TARGET}" type="box" size="{robot.fmt(self.target_half, self.target_half, 0.0005)}"
        pos="0 0 0.0005" material="target" mass="0.01" contype="0" conaffinity="0"/>
</body>"""

    def sample_layout(self, key: jax.Array) -> Layout:
        """A random layout (``placement``): RLBench's, the block and the target
        ``spacing`` apart, placed and turned as one (``geometry.place_layout``), or the
        earlier independent draws (``sample_independent``)."""
        if self.placement == "independent":
            return self.sample_independent(key)
        pieces = jnp.asarray([[-self.spacing / 2, 0.0, 0.0], [self.spacing / 2, 0.0, 0.0]])
        (block, target), _ = place_layout(
            key, pieces, self.base_region_x, self.base_region_y, self.base_yaw
        )
        return Layout(
            block_pose=jnp.stack([block[0], block[1], jnp.float32(self.block_half), block[2]]),
            target_pos=jnp.stack([target[0], target[1], jnp.float32(0.0)]),
        )

    def sample_independent(self, key: jax.Array) -> Layout:
        """The earlier layout: block xy ~ U(region), yaw ~ U(+-max_block_yaw); target xy ~
        U(region), the first of ``num_candidates`` draws whose distance to the block is in
        [min_distance, max_distance] (the last draw, clipped to that ring, if none is)."""
        k_block, k_yaw, k_target = jax.random.split(key, 3)
        lo = jnp.asarray([self.region_x[0], self.region_y[0]], jnp.float32)
        hi = jnp.asarray([self.region_x[1], self.region_y[1]], jnp.float32)
        block_xy = jax.random.uniform(k_block, (2,), minval=lo, maxval=hi)
        yaw = jax.random.uniform(k_yaw, (), minval=-self.max_block_yaw, maxval=self.max_block_yaw)
        cands = jax.random.uniform(k_target, (self.num_candidates, 2), minval=lo, maxval=hi)
        dist = jnp.linalg.norm(cands - block_xy, axis=-1)
        ok = (dist >= self.min_distance) & (dist <= self.max_distance)
        first = jnp.where(jnp.any(ok), jnp.argmax(ok), self.num_candidates - 1)
        offset = cands[first] - block_xy
        d = jnp.linalg.norm(offset)
        radius = jnp.clip(d, self.min_distance, self.max_distance)
        target_xy = block_xy + offset * radius / jnp.maximum(d, 1e-6)
        return Layout(
            block_pose=jnp.concatenate([block_xy, jnp.stack([jnp.float32(self.block_half), yaw])]),
            target_pos=jnp.concatenate([target_xy, jnp.zeros((1,), jnp.float32)]),
        )

    def layout_qpos(self, layout: Layout) -> jax.Array:
        """The task's ``q`` [9] at rest in ``layout``: block position and yaw
        quaternion, then the target's x and y."""
        x, y, z, yaw = layout.block_pose
        return jnp.concatenate([jnp.stack([x, y, z]), yaw_quat(yaw), layout.target_pos[:2]])

    def object_pose(self, q: jax.Array) -> jax.Array:
        """Block (x, y, z, yaw) [4]."""
        return jnp.concatenate([q[:3], yaw_of_quat(q[3:7])[None]])

    def target_pose(self, q: jax.Array) -> jax.Array:
        """Where the block centre rests when on the target's centre [4]: (target x,
        target y, ``block_half``, yaw 0; any yaw succeeds)."""
        z = jnp.full((1,), self.block_half, q.dtype)
        return jnp.concatenate([q[7:9], z, jnp.zeros((1,), q.dtype)])

    def success(self, q: jax.Array) -> jax.Array:
        """1.0 when the block centre lies inside the target square (and the block is on
        the table, not lifted or toppled over the edge), else 0.0."""
        block, target = q[:3], q[7:9]
        inside = jnp.all(jnp.abs(block[:2] - target) <= self.target_half)
        on_table = jnp.abs(block[2] - self.block_half) < 0.5 * self.block_half
        return (inside & on_table).astype(jnp.float32)

    def reward(self, success: jax.Array) -> jax.Array:
        """Sparse success reward, as RLBench's: 1 on a success state, else 0."""
        return success


TASKS: dict[str, Callable[[], Task]] = {
    SlideBlockToTarget.name: SlideBlockToTarget,
    CloseLaptopLid.name: CloseLaptopLid,
    CloseBox.name: CloseBox,
    BasketballInHoop.name: BasketballInHoop,
    OpenDrawer.name: OpenDrawer,
    ReachAndDrag.name: ReachAndDrag,
    MeatOnGrill.name: MeatOnGrill,
    MoveHanger.name: MoveHanger,
    Hockey.name: Hockey,
    ScoopWithSpatula.name: ScoopWithSpatula,
}


# The box pick-and-place stand-ins are instances of one parametrised task
# (``boxplace.PickPlace``).
TASKS.update({name: (lambda t=task: t) for name, task in boxplace.TASKS.items()})
# LIBERO's own tasks, built from its files (``envs.tabletop.libero_scene``).
TASKS.update({name: (lambda t=task: t) for name, task in libero_scene.TASKS.items()})


def make_task(name: str) -> Task:
    """The task of that name with its default settings; ValueError lists the known ones."""
    if name not in TASKS:
        raise ValueError(f"unknown tabletop task {name!r}; known tasks: {sorted(TASKS)}")
    return TASKS[name]()
