"""RLBench/Colosseum-style tabletop manipulation in MJX: the Panda-like arm and a task.

The scene (``envs.tabletop.scene``) is a table, the robot of ``envs.tabletop.robot``
and RLBench's cameras; a task (``envs.tabletop.tasks``) adds its objects, draws
their layout per episode and defines success, reward and a language
instruction (``env.instruction``), as RLBench tasks do (James et al., RA-L 2020).

Action ``a`` [7] in [-1, 1] (clipped): an end-effector delta pose and gripper
command, turned into joint position targets by
``robot.ee_delta_to_joint_targets`` (``(dx, dy, dz)`` x 1 cm and ``(droll,
dpitch, dyaw)`` x 3 deg in the world frame from the measured TCP pose; gripper
-1 closed, +1 open), then ``control_dt / 2 ms`` physics steps (20 Hz control).

Observations (dict): ``rgb`` [C, H, W, 3] uint8 (only with ``render=True``), the
cameras in ``env.camera_names`` order: ``TabletopConfig.cameras`` when given,
else the task's ``cameras`` (LIBERO's agent view and eye-in-hand for LIBERO's
tasks, ``envs.tabletop.libero_scene``, and the stand-ins of
``envs.tabletop.boxplace``), else DisDP's 0 left shoulder, 1 right shoulder, 2 wrist,
3 front; plus the overhead camera last with
``overhead=True``;
``proprio`` [8] TCP pose and gripper: position (m, world frame), orientation
quaternion (w, x, y, z; w >= 0) and the opening between the fingers (m), as
RLBench's ``gripper_pose`` + ``gripper_open``; ``joints`` [9] the 7 arm joint
angles (rad) and 2 finger positions (m).

Success: the task's condition on its part of ``qpos`` (``task.success``) and, for a
task that names them, RLBench's grasp conditions on the gripper's contacts
(``envs.tabletop.grasp``): ``must_hold`` bodies grasped (``GraspedCondition``),
``must_release`` bodies not (``NothingGrasped``).

Variations (``envs.tabletop.variation``): a task with RLBench's variations
(``num_variations``) draws one per episode from the reset key, or takes the one
``TabletopConfig.variation`` fixes, and keeps its index in ``qpos``; the episode's
instruction is one of that variation's paraphrases (``task.instructions``), drawn
from the reset key. ``info["task_variation"]`` is the index and
``info["instruction"]`` the instruction's position in ``env.instructions`` (every
variation's paraphrases in order; ``env.instruction_text``). A task whose look
depends on the variation (reach and drag's target colour) sets it in the
episode's render variation (``task.episode_look``), and ``render_qpos`` does the
same from a stored ``qpos``.

Physical variations (``mjxrobust.physics``): ``with_physics`` gives an episode its own
object sizes, frictions and masses, kept in ``info["physics"]``; its steps and renders
then use the model with those fields replaced (``model_of``), and a task's success
constants that follow an object's size (``size_fields``: field -> geom) are scaled by
that geom's scale. Without it the env runs its nominal model.

Reward: the task's, success-based (1 on a success step). ``done`` latches on
success; ``episode_steps`` is the time limit (``done`` at that step too, and
``metrics["truncated"]``). ``info`` carries the task's ``object_pose`` and
``target_pose`` (x, y, z, yaw; ``tasks.Task``), which the STL metrics and the
experts read, and the episode's render ``variation``. The robot's 9 joints come
first in ``qpos`` (``robot.NQ``), the task's after them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from envs.tabletop import grasp, robot, scene, tasks
from envs.tabletop import variation as variation_lib
from mjxrobust import physics as physics_lib
from mjxrobust import render as render_lib
from mjxrobust.env import MjxEnv


@dataclasses.dataclass(frozen=True)
class TabletopConfig:
    """Tabletop settings.

    Attributes:
      task: task name (``tasks.TASKS``).
      render: render camera frames into the observation.
      height: camera image height in pixels.
      width: camera image width in pixels.
      cameras: the cameras to render, in observation order (names of
        ``scene.camera_names()``); empty: the task's ``cameras`` if it has them, else
        DisDP's four (``scene.CAMERA_ORDER``).
      overhead: add RLBench's overhead camera as the last view (DisDP leaves it out).
      control_dt: seconds per env step, a multiple of the 2 ms physics step.
      episode_steps: control steps per episode (time limit).
      variation: the task's variation (module doc) for every episode; -1 draws one per
        episode. Only for tasks with variations.
      fixture_collisions: the task's fixtures (hoop, grill, rack, box, laptop)
        stop the gripper and the wrist, as RLBench's respondable fixtures do; off, the
        setting before (a task with a ``fixture_collisions`` field; others ignore it).
    """

    task: str = tasks.SlideBlockToTarget.name
    render: bool = True
    height: int = 64
    width: int = 64
    cameras: tuple[str, ...] = ()
    overhead: bool = False
    control_dt: float = 0.05
    episode_steps: int = 150
    variation: int = -1
    fixture_collisions: bool = True

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        task = tasks.make_task(self.task)
        count = getattr(task, "num_variations", 0)
        if count:
            variation_lib.check(self.variation, count, f"{self.task} (--variation)")
        elif self.variation != -1:
            raise ValueError(
                f"variation: task {self.task!r} has no variations, got {self.variation}"
            )
        if int(self.height) != self.height or int(self.width) != self.width:
            raise ValueError(f"image size must be integers, got {self.height}x{self.width}")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        n = self.control_dt / robot.TIMESTEP
        if self.control_dt <= 0.0 or abs(n - round(n)) > 1e-6:
            raise ValueError(
                f"control_dt must be a positive multiple of the {robot.TIMESTEP} s physics "
                f"step, got {self.control_dt}"
            )
        if self.episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1, got {self.episode_steps}")
        known = scene.camera_names()
        unknown = [c for c in self.cameras if c not in known]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(
                f"cameras must be distinct names among {known}, got {list(self.cameras)}"
            )
        if self.overhead and scene.OVERHEAD in self.cameras:
            raise ValueError("overhead=True adds the overhead camera; it is in cameras already")


def default_config() -> TabletopConfig:
    """Slide block to target, four 64x64 cameras, 20 Hz, 150 steps (7.5 s)."""
    return TabletopConfig()


def build_mj_model(task: tasks.Task) -> mujoco.MjModel:
    """The MuJoCo model of the scene with ``task``'s objects.

    A task with a ``solver_iterations`` attribute (a positive int) raises the
    constraint solver's iterations and line-search iterations to it for its scene
    (the scene's default is ``robot.build_xml``'s few iterations).
    """
    m = mujoco.MjModel.from_xml_string(scene.build_xml(task.asset_xml(), task.body_xml()))
    iterations = getattr(task, "solver_iterations", None)
    if iterations is not None:
        m.opt.iterations = max(m.opt.iterations, iterations)
        m.opt.ls_iterations = max(m.opt.ls_iterations, iterations)
    return m


def quat_canonical(q: jax.Array) -> jax.Array:
    """Unit quaternion [4] (w, x, y, z) with w >= 0 (q and -q are one rotation)."""
    return jnp.where(q[0] < 0.0, -q, q)


class Tabletop(MjxEnv):
    """A tabletop task as a brax ``Env`` over an MJX model (unbatched).

    ``ids`` are the robot's addresses,
    ``controller`` the differential-IK settings of the action.
    """

    def __init__(self, config: TabletopConfig | None = None):
        self.config = config or default_config()
        self.config.validate()
        c = self.config
        self.task = tasks.make_task(c.task)
        self.num_variations = getattr(self.task, "num_variations", 0)
        if self.num_variations:
            self.task = dataclasses.replace(self.task, variation=c.variation)
        if "fixture_collisions" in getattr(self.task, "__dataclass_fields__", {}):
            self.task = dataclasses.replace(self.task, fixture_collisions=c.fixture_collisions)
        self.task.validate()
        self.instruction = self.task.instruction
        per_variation = (
            [tuple(self.task.instructions(k)) for k in range(self.num_variations)]
            if self.num_variations
            else [(self.instruction,)]
        )
        # Every variation's paraphrases in order; a variation's are at offsets[k] + j.
        self.instructions: tuple[str, ...] = sum(per_variation, ())
        self._paraphrases = np.asarray([len(p) for p in per_variation], np.int32)
        self._offsets = np.concatenate([[0], np.cumsum(self._paraphrases)[:-1]]).astype(np.int32)
        base = tuple(c.cameras) or tuple(getattr(self.task, "cameras", scene.CAMERA_ORDER))
        cameras = base + ((scene.OVERHEAD,) if c.overhead else ())
        self.init_sim(build_mj_model(self.task), c.control_dt, cameras, c.height, c.width, c.render)
        self.ids = robot.robot_ids(self.mj_model)
        self.controller = robot.ControllerConfig()
        robot_qpos = self.ids.arm_qpos + self.ids.finger_qpos
        if robot_qpos != tuple(range(robot.NQ)) or self.mj_model.nq != robot.NQ + self.task.nq:
            raise ValueError(
                f"task {self.task.name!r}: expected the robot's joints at qpos[:{robot.NQ}] and "
                f"{self.task.nq} task coordinates after them, got nq={self.mj_model.nq}"
            )
        self.rest_qpos = np.asarray(robot.REST_Q + (0.0, 0.0), np.float32)  # fingers closed
        hold = tuple(getattr(self.task, "must_hold", ()))
        release = tuple(getattr(self.task, "must_release", ()))
        self.hold_ids = grasp.grasp_ids(self.mj_model, hold) if hold else None
        self.release_ids = grasp.grasp_ids(self.mj_model, release) if release else None
        # A task's success constants that scale with an object (field -> geom id).
        self.size_fields = {
            field: _geom_id(self.mj_model, geom, f"{self.task.name}.size_fields[{field!r}]")
            for field, geom in dict(getattr(self.task, "size_fields", {})).items()
        }

    # -- brax Env API -----------------------------------------------------------------

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        sizes: dict[str, tuple[int, ...]] = {}
        if self.config.render:
            sizes["rgb"] = (len(self.camera_names), self.config.height, self.config.width, 3)
        sizes.update(proprio=(8,), joints=(9,))
        return sizes

    @property
    def action_size(self) -> int:
        return 7

    def reset(self, rng: jax.Array) -> State:
        """An episode: the arm at ``robot.REST_Q`` with the gripper closed, a random layout."""
        key_layout, key_var = jax.random.split(rng)
        layout = self.task.sample_layout(key_layout)
        k = self.variation_index(jnp.asarray(self.task.layout_qpos(layout), jnp.float32))
        # A paraphrase ~ U over the variation's (its own stream: layouts stay as they were).
        j = jax.random.randint(jax.random.fold_in(rng, 1), (), 0, jnp.asarray(self._paraphrases)[k])
        instruction = jnp.asarray(self._offsets)[k] + j
        return self.state_at(layout, self.default_variation(key_var), instruction)

    def variation_index(self, task_q: jax.Array) -> jax.Array:
        """The episode's variation [] int32 from the task's ``q`` (0 for a task without)."""
        if not self.num_variations:
            return jnp.zeros((), jnp.int32)
        return self.task.index(task_q)

    def instruction_text(self, index: int | jax.Array) -> str:
        """The instruction at ``info["instruction"]`` (host side)."""
        return self.instructions[int(index)]

    def state_at(
        self,
        layout: Any,
        variation: render_lib.RenderVariation,
        instruction: jax.Array | None = None,
    ) -> State:
        """A resting state of the task's ``layout`` with the arm at rest (tests set
        layouts by hand); ``instruction`` indexes ``instructions`` (default: the
        variation's first paraphrase)."""
        task_q = jnp.asarray(self.task.layout_qpos(layout), jnp.float32)
        k = self.variation_index(task_q)
        if instruction is None:
            instruction = jnp.asarray(self._offsets)[k]
        variation = self.episode_look(task_q, variation)
        qpos = jnp.concatenate([jnp.asarray(self.rest_qpos), task_q])
        data = mjx.make_data(self.model).replace(qpos=qpos, ctrl=jnp.asarray(self.rest_qpos))
        # Kinematics only (no collision pass): contacts are found by the first
        # mjx.step, and a reset compiles in seconds instead of tens of seconds. Poses
        # at qpos, as ``advance`` leaves them after a step.
        data = self.poses_at_qpos(data)
        # No contact is known before the first step: every slot inactive, so a reset
        # state holds nothing (``envs.tabletop.grasp``).
        contact = data._impl.contact
        contact = contact.replace(dist=jnp.ones_like(contact.dist))
        data = data.replace(_impl=data._impl.replace(contact=contact))
        info = {
            "variation": variation,
            "step": jnp.zeros((), jnp.int32),
            "task_variation": k,
            "instruction": jnp.asarray(instruction, jnp.int32),
        }
        return self._finish(data, info, done=jnp.zeros(()))

    def episode_look(
        self, task_q: jax.Array, variation: render_lib.RenderVariation
    ) -> render_lib.RenderVariation:
        """``variation`` with the look the task's variation in ``task_q`` gives (reach and
        drag's target colour); unchanged for a task whose variations look alike."""
        look = getattr(self.task, "episode_look", None)
        return variation if look is None else look(self.mj_model, task_q, variation)

    def step(self, state: State, action: jax.Array) -> State:
        """Joint targets from ``action`` (module doc), then ``n_substeps`` physics steps."""
        data, model = state.pipeline_state, self.model_of(state.info)
        ctrl = robot.ee_delta_to_joint_targets(
            model, data, action, self.ids, self.controller, poses_at_qpos=True
        )
        data = self.advance(data.replace(ctrl=ctrl), model)
        info = dict(state.info, step=state.info["step"] + 1)
        return self._finish(data, info, done=state.done)

    # -- physical variations ------------------------------------------------------------

    def nominal_physics(self) -> physics_lib.PhysicsVariation:
        """The model's own sizes, frictions and masses (``mjxrobust.physics.nominal``)."""
        return physics_lib.nominal(self.mj_model)

    def model_of(self, info: dict[str, Any]) -> mjx.Model:
        """The model an episode steps and renders under: ``model`` with the episode's
        physical variation applied, or ``model`` itself for an episode without one."""
        if "physics" not in info:
            return self.model
        return physics_lib.apply(self.model, info["physics"])

    def with_physics(self, state: State, physics: physics_lib.PhysicsVariation) -> State:
        """The reset ``state`` under the physical variation ``physics``: kept in
        ``info["physics"]``, the reset ``qpos`` moved by its ``qpos_offset`` (a scaled
        object resting on its support), poses, observation and success recomputed."""
        info = dict(state.info, physics=physics)
        data = state.pipeline_state
        data = data.replace(qpos=data.qpos + physics.qpos_offset)
        data = self.poses_at_qpos(data, self.model_of(info))
        return self._finish(data, info, done=state.done)

    def episode_task(self, info: dict[str, Any]) -> tasks.Task:
        """The task with its size-dependent constants (``size_fields``) scaled by the
        episode's object sizes (``info["physics"].geom_scale``)."""
        if "physics" not in info or not self.size_fields:
            return self.task
        scale = info["physics"].geom_scale

        def scaled(value, s):  # a length, or a tuple of them (half extents)
            return tuple(v * s for v in value) if isinstance(value, tuple) else value * s

        return dataclasses.replace(
            self.task,
            **{f: scaled(getattr(self.task, f), scale[g]) for f, g in self.size_fields.items()},
        )

    # -- pieces -----------------------------------------------------------------------

    @staticmethod
    def task_q(qpos: jax.Array) -> jax.Array:
        """The task's coordinates ``qpos[robot.NQ:]`` (``tasks.Task``)."""
        return qpos[robot.NQ :]

    def look_at(
        self, qpos: jax.Array, variation: render_lib.RenderVariation
    ) -> render_lib.RenderVariation:
        """``episode_look`` of the task's coordinates in ``qpos`` (``render_qpos``)."""
        return self.episode_look(self.task_q(qpos), variation)

    def render_qpos_under(
        self,
        qpos: jax.Array,
        variation: render_lib.RenderVariation,
        physics: physics_lib.PhysicsVariation | None,
    ):
        """``render_qpos`` under an episode's physical variation (None: nominal); ``qpos``
        as the episode's states hold it (its ``qpos_offset`` already applied)."""
        model = None if physics is None else physics_lib.apply(self.model, physics)
        return self.render_qpos(qpos, variation, model)

    def proprio(self, data: mjx.Data) -> jax.Array:
        """TCP position [3], quaternion [4] (w >= 0) and finger opening [1]."""
        pos = data.site_xpos[self.ids.tcp_site]
        quat = quat_canonical(data.xquat[self.ids.tcp_body])  # the TCP site is unrotated
        width = data.qpos[np.asarray(self.ids.finger_qpos)].sum()
        return jnp.concatenate([pos, quat, width[None]])

    def success(self, data: mjx.Data, info: dict[str, Any] | None = None) -> jax.Array:
        """1.0 on a success state, else 0.0: the task's condition on ``qpos`` and its
        grasp conditions on ``data``'s contacts (module doc); ``info``: the episode's, for
        its physical variation (``episode_task``)."""
        task = self.task if info is None else self.episode_task(info)
        ok = task.success(self.task_q(data.qpos))
        if self.hold_ids is not None:
            ok = ok * grasp.grasped(data, self.hold_ids)
        if self.release_ids is not None:
            ok = ok * grasp.nothing_grasped(data, self.release_ids)
        return ok

    def observe(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """Observation dict: ``rgb`` (with render), ``proprio``, ``joints``."""
        obs: dict[str, jax.Array] = {}
        if self.config.render:
            obs["rgb"] = self.render(data, info["variation"], self.model_of(info)).rgb
        obs["proprio"] = self.proprio(data)
        obs["joints"] = data.qpos[np.asarray(self.ids.arm_qpos + self.ids.finger_qpos)]
        return obs

    def _finish(self, data: mjx.Data, info: dict[str, Any], done: jax.Array) -> State:
        # ``data``'s poses are at its qpos (``state_at``, ``advance``), so frames and
        # proprio match the reported state.
        q = self.task_q(data.qpos)
        success = self.success(data, info)
        truncated = (info["step"] >= self.config.episode_steps).astype(jnp.float32)
        done = jnp.maximum(done, jnp.maximum(success, truncated))
        info = dict(
            info, object_pose=self.task.object_pose(q), target_pose=self.task.target_pose(q)
        )
        metrics = {"success": success, "truncated": truncated}
        return State(data, self.observe(data, info), self.task.reward(success), done, metrics, info)


def _geom_id(mj_model: mujoco.MjModel, name: str, where: str) -> int:
    gid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)
    if gid < 0:
        raise ValueError(f"no geom {name!r} in the scene: {where}")
    return int(gid)


def stl_inputs(info: dict) -> tuple:
    """Step infos [E, T, ...] -> (object xyz, 0, target xyz, 0, "yaw") for the STL
    metrics (``envs.registry.TaskSpec.stl_inputs``).

    RLBench's success conditions are positional (a block inside a patch, a lid
    shut), so the rotation term is neutralised: both yaws are 0 and only the
    object's distance to its target pose counts against the 2 cm margin.
    """
    obj, target = info["object_pose"], info["target_pose"][:, 0]
    return (
        obj[..., :3],
        jnp.zeros_like(obj[..., 3]),
        target[:, :3],
        jnp.zeros_like(target[:, 3]),
        "yaw",
    )
