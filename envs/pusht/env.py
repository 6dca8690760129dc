"""Push-T in MJX with a fixed scene camera and a tool-mounted camera.

The task of the diffusion-policy / LeRobot Push-T benchmark, scaled to metres
(1 px = 1 mm): a round tool tip, position-controlled in the table plane,
pushes a T-shaped block into the T drawn on the table at the goal pose
(0, 0, pi/4). Control runs at 10 Hz over 300 steps (30 s).

Two mechanics (``PushTConfig.mechanics``): "gym-pusht", the default, is the
benchmark's own (pymunk in gym-pusht: a kinematic PD-driven tip at 100 Hz,
frictionless contact, a block that moves only while pushed), reproduced in JAX by
``envs.pusht.mechanics``; "mjx-friction" is MuJoCo's contact dynamics at 200 Hz with
a 1 kg tool on position actuators, tool-block friction and Coulomb table friction.

Cameras follow the Push-T setup of "DINOv2 diffusion policy OOD" (Sec. III-A):
``scene`` oversees the workspace; ``tool`` sits 30 cm up the tool's bar and
looks down ahead of the tip, so the block stays in view while it is pushed.

Success follows that paper's margin: block within 2 cm and 10 deg of the goal.
The benchmark's coverage (overlap of block and goal areas) is reported too.

``PushTConfig.look="gym-pusht"`` replaces both cameras with gym-pusht's own frame
(its 2-D pygame drawing resized to H x W, drawn by ``envs.pusht.look``), and
``interface="gym-pusht"`` gives gym-pusht's ``pixels_agent_pos`` observation and
takes its actions (absolute targets in its 512-pixel frame), so a policy made for
gym-pusht steps this env unchanged.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from envs.pusht import geometry, look, mechanics
from mjxrobust import render as render_lib
from mjxrobust.env import MjxEnv
from mjxrobust.metrics import wrap_angle

XML_PATH = pathlib.Path(__file__).with_name("pusht.xml")
GOAL_POSE = (0.0, 0.0, float(np.pi / 4))
CAMERA_NAMES = ("scene", "tool")
WORKSPACE = 0.256  # half side of the 512 mm square workspace
OBS_MODES = ("image", "hybrid", "state")
ACTION_MODES = ("absolute", "delta")
PROPRIO_DIM = {"image": 0, "hybrid": 2, "state": 6}
MECHANICS = ("gym-pusht", "mjx-friction")
LOOKS = ("mjx", "gym-pusht")
INTERFACES = ("native", "gym-pusht")


@dataclasses.dataclass(frozen=True)
class PushTConfig:
    """Push-T settings.

    Attributes:
      obs_mode: "image" gives only camera frames; "hybrid" adds the TCP (x, y);
        "state" gives no frames but the low-dimensional state of Diffusion Policy's
        low-dim Push-T: TCP (x, y) and block (x, y, cos yaw, sin yaw).
      action_mode: "absolute": an action is the tool's (x, y) position target, as in
        the benchmark; "delta": it is the target's offset from the tool's current
        position (a relative end-effector action, as most arm setups command).
        Demonstrations are stored as absolute targets and converted with
        ``action_from_target``.
      render: render camera frames into the observation (off for physics-only
        rollouts such as demonstration collection).
      height: camera image height in pixels.
      width: camera image width in pixels.
      control_dt: seconds per env step (the benchmark's 10 Hz).
      episode_steps: control steps per episode (the benchmark's 300).
      success_pos_tol: success margin on the block position, metres.
      success_rot_tol: success margin on the block yaw, radians (10 deg).
      block_range: half side of the square the block's initial position is drawn from.
      tool_range: half side of the square the tool's initial position is drawn from.
      min_init_error: initial block poses closer to the goal than this normalised
        SE(3) distance are redrawn, so no episode starts solved.
      mechanics: "gym-pusht" (the benchmark's pymunk mechanics at 100 Hz, see
        ``envs.pusht.mechanics``) or "mjx-friction" (MuJoCo contacts at 200 Hz with a
        compliant tool, tool-block friction 0.6 and table friction), kept as a physics
        variation. Under "gym-pusht" the block's qvel holds the pending velocity of its
        centre of gravity (vx, vy, w) and the tool's qvel its PD velocity.
      look: "mjx" (the ``scene`` and ``tool`` cameras ray-cast by ``mjxrobust.render``)
        or "gym-pusht" (one camera, ``scene``, drawn as gym-pusht draws its frames:
        ``envs.pusht.look``). Render variations (colours, lights, camera poses) apply to
        the "mjx" look only.
      interface: "native" (``rgb`` and ``proprio`` in metres, actions in metres) or
        "gym-pusht" (gym-pusht's ``obs_type="pixels_agent_pos"``: ``pixels`` [H, W, 3]
        uint8 and ``agent_pos`` [2] in its pixel frame; an action is the absolute
        target in that frame, [0, 512]^2). Needs ``look="gym-pusht"`` and
        ``action_mode="absolute"``.
    """

    obs_mode: Literal["image", "hybrid", "state"] = "hybrid"
    action_mode: Literal["absolute", "delta"] = "absolute"
    render: bool = True
    height: int = 96
    width: int = 96
    control_dt: float = 0.1
    episode_steps: int = 300
    success_pos_tol: float = 0.02
    success_rot_tol: float = float(np.deg2rad(10.0))
    block_range: float = 0.15
    tool_range: float = 0.20
    min_init_error: float = 2.0
    mechanics: Literal["gym-pusht", "mjx-friction"] = "gym-pusht"
    look: Literal["mjx", "gym-pusht"] = "mjx"
    interface: Literal["native", "gym-pusht"] = "native"

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {self.obs_mode!r}")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {self.action_mode!r}")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        if self.block_range + geometry.RADIUS > WORKSPACE:
            raise ValueError("block_range puts the block outside the 0.256 m workspace")
        if self.mechanics not in MECHANICS:
            raise ValueError(f"mechanics must be one of {MECHANICS}, got {self.mechanics!r}")
        if self.obs_mode == "image" and not self.render:
            raise ValueError("obs_mode='image' needs render=True: the observation would be empty")
        if self.look not in LOOKS:
            raise ValueError(f"look must be one of {LOOKS}, got {self.look!r}")
        if self.interface not in INTERFACES:
            raise ValueError(f"interface must be one of {INTERFACES}, got {self.interface!r}")
        if self.interface == "gym-pusht" and (
            self.look != "gym-pusht" or not self.render or self.action_mode != "absolute"
        ):
            raise ValueError(
                "interface='gym-pusht' needs look='gym-pusht', render=True and "
                f"action_mode='absolute' (got look={self.look!r}, render={self.render}, "
                f"action_mode={self.action_mode!r})"
            )


@dataclasses.dataclass(frozen=True)
class GymLookConfig(PushTConfig):
    """Push-T seen as gym-pusht draws it (the ``pusht-gym-look`` task): ``PushTConfig``
    whose ``look`` defaults to "gym-pusht", so collection, training and evaluation
    CLIs that name the task render its frames."""

    look: Literal["mjx", "gym-pusht"] = "gym-pusht"


def default_config() -> PushTConfig:
    """The benchmark's settings with 96x96 cameras and hybrid observations."""
    return PushTConfig()


class PushT(MjxEnv):
    """Push-T as a brax ``Env`` over an MJX model (unbatched; vmap it or use brax wrappers)."""

    # How ``metrics["coverage"]`` is computed, recorded beside the figures made from it.
    coverage_method = geometry.COVERAGE_METHOD

    def __init__(self, config: PushTConfig | None = None):
        self.config = config or default_config()
        self.config.validate()
        c = self.config
        mj_model = mujoco.MjModel.from_xml_path(str(XML_PATH))
        if c.mechanics == "gym-pusht":
            mj_model.opt.timestep = mechanics.DT
        self.gym_look = c.look == "gym-pusht"
        # gym-pusht's look draws its own frame: no ray-cast cameras then.
        cameras = ("scene",) if self.gym_look else CAMERA_NAMES
        self.init_sim(
            mj_model, c.control_dt, cameras, c.height, c.width, c.render and not self.gym_look
        )
        self._qadr = {
            name: int(self.mj_model.jnt_qposadr[self.mj_model.joint(name).id])
            for name in ("block_x", "block_y", "block_yaw", "tool_x", "tool_y")
        }
        self._dofadr = {
            name: int(self.mj_model.jnt_dofadr[self.mj_model.joint(name).id]) for name in self._qadr
        }
        self.goal_pose = jnp.asarray(GOAL_POSE, jnp.float32)

    # -- brax Env API -----------------------------------------------------------------

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        sizes: dict[str, tuple[int, ...]] = {}
        if self.config.interface == "gym-pusht":
            return {"pixels": (self.config.height, self.config.width, 3), "agent_pos": (2,)}
        if self.config.render:
            sizes["rgb"] = (len(self.camera_names), self.config.height, self.config.width, 3)
        if PROPRIO_DIM[self.config.obs_mode]:
            sizes["proprio"] = (PROPRIO_DIM[self.config.obs_mode],)
        return sizes

    @property
    def action_size(self) -> int:
        return 2

    def reset(self, rng: jax.Array) -> State:
        """Draws block and tool poses (distributions in ``sample_init``) and renders."""
        key_init, key_var = jax.random.split(rng)
        block_pose, tool_pos = self.sample_init(key_init)
        return self._start(key_var, block_pose, tool_pos)

    def reset_to_state(self, rng: jax.Array, block_pose: jax.Array, tool_pos: jax.Array) -> State:
        """An episode's start at a given block pose [3] (any yaw) and tool position [2]
        (m), at rest: e.g. the initial states of another simulator's episodes. ``rng``
        draws the render variation."""
        block_pose = jnp.asarray(block_pose, jnp.float32)
        block_pose = block_pose.at[2].set(wrap_angle(block_pose[2]))
        return self._start(rng, block_pose, jnp.asarray(tool_pos, jnp.float32))

    def _start(self, key_var: jax.Array, block_pose: jax.Array, tool_pos: jax.Array) -> State:
        qpos = self.qpos_from(block_pose, tool_pos)
        data = mjx.make_data(self.model).replace(qpos=qpos, ctrl=tool_pos)
        data = mjx.forward(self.model, data)
        info = {
            "variation": self.default_variation(key_var),
            "target_pose": self.goal_pose,
            "block_pose": block_pose,
            "tool_pos": tool_pos,
            "step": jnp.zeros((), jnp.int32),
        }
        return self._finish(data, info, done=jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        """Sets the tool's position target from ``action`` (metres; see ``action_mode``)
        for one control step."""
        data = state.pipeline_state
        ctrl = jnp.clip(self.target_from_action(data.qpos, action), -WORKSPACE, WORKSPACE)
        data = data.replace(ctrl=ctrl)
        if self.config.mechanics == "gym-pusht":
            # gym-pusht's mechanics set qpos directly: poses follow by kinematics.
            data = self._step_gym_pusht(data)
            data = self.poses_at_qpos(data) if self.cameras is not None else data
        else:
            data = self.advance(data)
        info = dict(state.info, step=state.info["step"] + 1)
        info["block_pose"] = self.block_pose(data.qpos)
        info["tool_pos"] = self.tool_pos(data.qpos)
        return self._finish(data, info, done=state.done)

    def _step_gym_pusht(self, data: mjx.Data) -> mjx.Data:
        """``n_substeps`` 10 ms steps of gym-pusht's mechanics towards ``data.ctrl``."""
        a, d = self._qadr, self._dofadr
        block_q = jnp.asarray([a["block_x"], a["block_y"], a["block_yaw"]])
        block_v = jnp.asarray([d["block_x"], d["block_y"], d["block_yaw"]])
        tool_q = jnp.asarray([a["tool_x"], a["tool_y"]])
        tool_v = jnp.asarray([d["tool_x"], d["tool_y"]])
        carry = (data.qpos[block_q], data.qvel[block_v], data.qpos[tool_q], data.qvel[tool_v])

        def substep_body(c, _):
            return mechanics.step_substep(*c, data.ctrl), None

        (pose, twist, tool, vel), _ = jax.lax.scan(
            substep_body, carry, None, length=self.n_substeps
        )
        qpos = data.qpos.at[block_q].set(pose).at[tool_q].set(tool)
        qvel = data.qvel.at[block_v].set(twist).at[tool_v].set(vel)
        return data.replace(qpos=qpos, qvel=qvel, time=data.time + self.config.control_dt)

    # -- pieces -----------------------------------------------------------------------

    def sample_init(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Initial block pose [3] and tool position [2].

        block xy ~ U(-block_range, block_range)^2, yaw ~ U(-pi, pi), redrawn (8
        candidates, first acceptable kept) while within ``min_init_error`` of the
        goal; tool xy ~ U(-tool_range, tool_range)^2, redrawn while it overlaps
        the block (signed distance < tool radius + 1 cm).
        """
        k_block, k_yaw, k_tool = jax.random.split(key, 3)
        num = 8
        c = self.config
        xy = jax.random.uniform(k_block, (num, 2), minval=-c.block_range, maxval=c.block_range)
        yaw = jax.random.uniform(k_yaw, (num, 1), minval=-jnp.pi, maxval=jnp.pi)
        blocks = jnp.concatenate([xy, yaw], -1)
        err = self.normalised_error(blocks, self.goal_pose)
        block = blocks[jnp.argmax(err > c.min_init_error)]
        tools = jax.random.uniform(k_tool, (num, 2), minval=-c.tool_range, maxval=c.tool_range)
        sd = geometry.signed_distance(geometry.to_local(block, tools))
        tool = tools[jnp.argmax(sd > 0.015 + 0.01)]
        return block, tool

    def target_from_action(self, qpos: jax.Array, action: jax.Array) -> jax.Array:
        """The tool's absolute position target [2] that ``action`` commands at ``qpos``."""
        if self.config.interface == "gym-pusht":
            return look.from_pixels(action)
        if self.config.action_mode == "delta":
            return self.tool_pos(qpos) + action
        return action

    def action_from_target(self, qpos: jax.Array, target: jax.Array) -> jax.Array:
        """The action [2] commanding absolute position target ``target`` at ``qpos``
        (the inverse of ``target_from_action``)."""
        if self.config.interface == "gym-pusht":
            return look.to_pixels(target)
        if self.config.action_mode == "delta":
            return target - self.tool_pos(qpos)
        return target

    def qpos_from(self, block_pose: jax.Array, tool_pos: jax.Array) -> jax.Array:
        """Generalised positions for a block pose [3] and tool position [2]."""
        q = jnp.zeros(self.mj_model.nq)
        idx = [self._qadr[n] for n in ("block_x", "block_y", "block_yaw", "tool_x", "tool_y")]
        return q.at[jnp.asarray(idx)].set(jnp.concatenate([block_pose, tool_pos]))

    def block_pose(self, qpos: jax.Array) -> jax.Array:
        """(x, y, yaw) [3] of the block, yaw wrapped to (-pi, pi]."""
        a = self._qadr
        pose = qpos[jnp.asarray([a["block_x"], a["block_y"], a["block_yaw"]])]
        return pose.at[2].set(wrap_angle(pose[2]))

    def tool_pos(self, qpos: jax.Array) -> jax.Array:
        """(x, y) [2] of the tool tip (the TCP)."""
        return qpos[jnp.asarray([self._qadr["tool_x"], self._qadr["tool_y"]])]

    def normalised_error(self, block_pose: jax.Array, goal_pose: jax.Array) -> jax.Array:
        """max(|dp| / pos_tol, |dyaw| / rot_tol): < 1 inside the success margin."""
        dp = jnp.linalg.norm(block_pose[..., :2] - goal_pose[..., :2], axis=-1)
        dr = jnp.abs(wrap_angle(block_pose[..., 2] - goal_pose[..., 2]))
        return jnp.maximum(dp / self.config.success_pos_tol, dr / self.config.success_rot_tol)

    def default_variation(self, key: jax.Array) -> render_lib.RenderVariation:
        """The training look: colours of the MJCF, default light, no camera offsets (two
        cameras' entries, under gym-pusht's look too)."""
        del key  # the nominal look is deterministic; perturbation suites sample their own
        return render_lib.default_variation(self.mj_model, len(CAMERA_NAMES))

    def render_qpos(self, qpos: jax.Array, variation: Any) -> render_lib.Frames:
        """Renders the cameras at generalised positions ``qpos`` (e.g. stored demo states)."""
        if not self.config.render:
            raise ValueError("this env was built with render=False; build it with render=True")
        if self.gym_look:
            rgb = self.gym_pusht_frame(qpos)[None]
            c, h, w = rgb.shape[:3]
            return render_lib.Frames(
                rgb=rgb,
                depth=jnp.full((c, h, w), jnp.inf, jnp.float32),
                seg=jnp.full((c, h, w), -1, jnp.int32),
            )
        return super().render_qpos(qpos, variation)

    def gym_pusht_frame(self, qpos: jax.Array) -> jax.Array:
        """gym-pusht's observation frame [H, W, 3] uint8 of the state at ``qpos``."""
        c = self.config
        return look.draw(self.block_pose(qpos), self.tool_pos(qpos), c.height, c.width)

    def observe(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """Observation dict of the design: ``rgb`` [C, H, W, 3] uint8 and ``proprio`` [2];
        under ``interface="gym-pusht"`` gym-pusht's ``pixels`` [H, W, 3] uint8 and
        ``agent_pos`` [2] (its pixel frame)."""
        obs: dict[str, jax.Array] = {}
        if self.config.interface == "gym-pusht":
            obs["pixels"] = self.gym_pusht_frame(data.qpos)
            obs["agent_pos"] = look.to_pixels(self.tool_pos(data.qpos))
            return obs
        if self.config.render and self.gym_look:
            obs["rgb"] = self.gym_pusht_frame(data.qpos)[None]
        elif self.config.render:
            obs["rgb"] = self.render(data, info["variation"]).rgb
        if self.config.obs_mode != "image":
            obs["proprio"] = self.proprio_from_qpos(data.qpos)
        return obs

    def proprio_from_qpos(self, qpos: jax.Array) -> jax.Array:
        """The low-dim observation of ``obs_mode`` at ``qpos`` (also for stored demo states):
        TCP (x, y) for "hybrid", TCP (x, y) + block (x, y, cos yaw, sin yaw) for "state"."""
        tool = self.tool_pos(qpos)
        if self.config.obs_mode != "state":
            return tool
        x, y, yaw = self.block_pose(qpos)
        return jnp.concatenate([tool, jnp.stack([x, y, jnp.cos(yaw), jnp.sin(yaw)])])

    def _finish(self, data: mjx.Data, info: dict[str, Any], done: jax.Array) -> State:
        # ``data``'s poses are at its qpos (``mjx.forward`` at a start, ``advance`` or
        # kinematics after a step), so the frames match the reported poses.
        err = self.normalised_error(info["block_pose"], info["target_pose"])
        cov = geometry.coverage(info["block_pose"], info["target_pose"])
        success = (err < 1.0).astype(jnp.float32)
        metrics = {"success": success, "coverage": cov, "pose_error": err}
        # Reward is the benchmark's: coverage / 0.95, clipped to 1.
        reward = jnp.clip(cov / 0.95, 0.0, 1.0)
        return State(data, self.observe(data, info), reward, done, metrics, info)
