"""PCB insertion of through-hole parts in MJX (the MVDeepMDP / Bartyzel et al. task).

A compliant tool holds an electronic part (or a 3D-printed block) a few
millimetres above its insertion site; the agent moves the tool centre point
(TCP, the centre of the lead tips) by relative translations and a rotation about
the tool axis until the leads are through the holes (MVDeepMDP Sec. III-A, IV).
Scene and frames: ``envs.insertion.scene``; variants: ``envs.insertion.variants``.

Action ``a`` in [-1, 1]^4 (clipped): ``(dx, dy, dz, dyaw)`` scaled by 2 mm and
1 deg, in the workspace (insertion-pose) frame. As with the paper's Cartesian
admittance control, the action moves the tool's *target* pose: ``target += scale *
a`` (yaw target clipped to +-45 deg, the tool's rotation limit), and the
position actuators of finite stiffness (2 N/mm, 0.9 N m/rad) pull the TCP
towards it, so a blocked tool builds up contact force instead of penetrating.

Observations (dict): ``rgb`` [2, H, W, 3] uint8 from the two tool cameras at
30 deg to the tool axis (``view1``, ``view2``; only with ``render=True``);
``proprio`` [6] TCP pose relative to the insertion pose (x, y, z metres, then
Euler roll, pitch, yaw radians; roll and pitch are 0, the tool turns about z
only); ``twist`` [6] TCP velocity (vx, vy, vz m/s, wx, wy, wz rad/s), workspace
frame; ``force`` [6] (Fx, Fy, Fz N, Tx, Ty, Tz N m), the wrench the world exerts
on the tool, from MJX force and torque sensors at the tool mount, in the sensor
frame (pressing down on the board reads Fz > 0).

Reward (per step, on the state after the action), a Bartyzel et al.-style shaped
reward with success bonus and failure penalty (the MVDeepMDP paper uses theirs
without restating it; this is our reconstruction, its constants are config fields):

    e_t = ||p_t - p*|| / pos_scale + |wrap(psi_t - psi*)| / rot_scale
    r_t = -tanh(e_t) + success_bonus * success_t - failure_penalty * failure_t

with ``p`` the TCP position, ``psi`` its yaw, ``p*, psi*`` the insertion pose,
``pos_scale`` 10 mm, ``rot_scale`` 15 deg, bonus 10, penalty 100 (larger than
any episode's sum of shaping terms, so failing early never pays).
``success_t``: leads inserted, i.e. TCP depth within ``success_depth_tol`` of the
insertion depth (``z <= z* + tol``) with ``|xy - xy*| <= success_xy_tol`` and
``|yaw err| <= success_yaw_tol``. ``failure_t``: the TCP left the cylindrical
workspace (horizontal distance > 15 mm; the height is unlimited) or the
contact force exceeded ``force_limit`` (``||F|| > 30 N``). The episode ends
(``done = 1``) on success or failure; brax's ``EpisodeWrapper`` adds the time limit.

Initial pose: ``xy ~ U(-5, 5)^2 mm``, ``yaw ~ U(-15, 15) deg`` around the
insertion site, lead tips ``start_height`` above the board (2-20 mm, a
curriculum may raise it per episode through ``reset_at``).

Target-pose estimation error. On the real cell the insertion poses are not known
exactly: a PCB's come from its CAD model projected into the workspace through
fiducial markers, a block's were measured by hand (MVDeepMDP Sec. IV-A). So
``proprio`` is the TCP pose relative to an *estimated* insertion pose, the true one
moved by an error ``e = (dx, dy, dz, dyaw)`` drawn once per episode from the
episode's key (``info["pose_error"]``): each component ~ N(0, sigma^2) truncated at
two sigma (a bounded error; a gross misregistration is not modelled), and

    proprio = (p - p* - (dx, dy, dz), 0, 0, wrap(psi - psi* - dyaw)).

The estimate's axes are the workspace's, so observation and action axes agree (on
the cell both are the estimated frame; the rotation of the xy reading this leaves
out is at most 2 sigma_yaw times the distance from the site: 0.26 mm at the
workspace edge, nothing at the hole). Reward, success and failure stay defined on
the true pose, and the scripted expert reads the true pose (``info["rel_pose"]``).

Defaults. The paper gives no figure for either estimate, only how each was made;
ours are chosen as follows, smaller for the PCBs than for the blocks:

- PCB (CAD + fiducials): sigma_xy = 0.5 mm, sigma_z = 0.3 mm, sigma_yaw = 0.5 deg.
  The CAD hole positions are exact to the board's manufacture (about 0.1 mm); the
  error is the markers' registration, a camera estimate at arm's length, good to
  about a millimetre at two sigma laterally. The board lies on its fixture with the
  markers in its plane, so its height is off by its thickness tolerance and bow,
  a few tenths of a millimetre. A 0.5 mm error over markers some 60 mm apart is
  0.5 deg of yaw.
- Block (measured by hand): sigma_xy = 1 mm, sigma_z = 0.5 mm, sigma_yaw = 1 deg,
  twice the PCB's laterally and in yaw: a hand measurement is good to about a
  millimetre.

The lateral errors are larger than the hole clearances (0.15 mm on layouts 1-2, 0.08
mm on layout 3, 0.5 mm on the block mockup; ``variants``) and comparable with the 1 mm
success tolerance. A rounded lead slides in while its centre is over the hole (within
lead radius + clearance of the site), so a PCB part pushed straight down at the
estimated pose lands beside its holes in about half the episodes; a block's wide
pegs still find theirs. Setting every ``*pose_error*`` field to 0 gives the exact pose
stream of the env before the error model, bit for bit (runs from before load so:
``lab.configs.rl.LEGACY_VALUES``).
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

from envs.insertion import scene, variants
from mjxrobust import render as render_lib
from mjxrobust.env import MjxEnv
from mjxrobust.metrics import wrap_angle

CAMERA_NAMES = ("view1", "view2")
ACTION_SCALE = (0.002, 0.002, 0.002, float(np.deg2rad(1.0)))  # m, m, m, rad per unit action
WORKSPACE_RADIUS = 0.015
MAX_YAW = float(np.pi / 4)
JOINTS = ("tool_x", "tool_y", "tool_z", "tool_yaw")
# The config fields of the target-pose estimation error; all 0 = the exact pose stream.
POSE_ERROR_FIELDS = (
    "pose_error_xy",
    "pose_error_z",
    "pose_error_yaw",
    "block_pose_error_xy",
    "block_pose_error_z",
    "block_pose_error_yaw",
)


@dataclasses.dataclass(frozen=True)
class InsertionConfig:
    """Insertion settings.

    Attributes:
      part: electronic part type 1-7 (``variants.PARTS``; 1 is the training part).
      layout: PCB layout 1-3 (``variants.LAYOUTS``; 1 training, 2 assembled
        surroundings, 3 other design, laminate colour and clearance).
      block: 3D-printed block 1-6 on the mockup (``variants.BLOCKS``) instead of a
        part; 0 for none (then ``part`` and ``layout`` apply).
      render: render camera frames into the observation.
      height: camera image height in pixels (the paper: 128).
      width: camera image width in pixels.
      control_dt: seconds per env step.
      start_height: lead tips' initial height above the board top, metres (the
        paper's curriculum: 2 mm rising to 20 mm).
      init_xy_range: initial TCP offset xy ~ U(-r, r)^2, metres.
      init_yaw_range: initial yaw ~ U(-r, r), radians.
      workspace_radius: radius of the cylindrical workspace, metres.
      force_limit: contact force norm that ends the episode as a failure, N.
      success_depth_tol: success once the TCP is within this of the insertion depth.
      success_xy_tol: success needs the TCP this close to the site horizontally.
      success_yaw_tol: success needs the yaw this close to the site's, radians.
      reward_pos_scale: position scale of the shaping term, metres.
      reward_rot_scale: yaw scale of the shaping term, radians.
      success_bonus: reward added on the step of success.
      failure_penalty: reward subtracted on the step of failure.
      pose_error_xy: std of the estimated insertion pose's x and y error on a PCB,
        metres (module doc; truncated at two std; 0 = the exact pose).
      pose_error_z: std of its height error on a PCB, metres.
      pose_error_yaw: std of its yaw error on a PCB, radians.
      block_pose_error_xy: the same as ``pose_error_xy`` for a block on the mockup.
      block_pose_error_z: the same as ``pose_error_z`` for a block.
      block_pose_error_yaw: the same as ``pose_error_yaw`` for a block.
    """

    part: int = 1
    layout: int = 1
    block: int = 0
    render: bool = True
    height: int = 64
    width: int = 64
    control_dt: float = 0.1
    start_height: float = 0.02
    init_xy_range: float = 0.005
    init_yaw_range: float = float(np.deg2rad(15.0))
    workspace_radius: float = WORKSPACE_RADIUS
    force_limit: float = 30.0
    success_depth_tol: float = 0.0005
    success_xy_tol: float = 0.001
    success_yaw_tol: float = float(np.deg2rad(5.0))
    reward_pos_scale: float = 0.01
    reward_rot_scale: float = float(np.deg2rad(15.0))
    success_bonus: float = 10.0
    failure_penalty: float = 100.0
    pose_error_xy: float = 0.0005
    pose_error_z: float = 0.0003
    pose_error_yaw: float = float(np.deg2rad(0.5))
    block_pose_error_xy: float = 0.001
    block_pose_error_z: float = 0.0005
    block_pose_error_yaw: float = float(np.deg2rad(1.0))

    @property
    def pose_error_std(self) -> tuple[float, float, float]:
        """(sigma_xy m, sigma_z m, sigma_yaw rad) of this variant's target-pose estimate:
        the block fields on the mockup, the PCB fields otherwise."""
        if self.block:
            return self.block_pose_error_xy, self.block_pose_error_z, self.block_pose_error_yaw
        return self.pose_error_xy, self.pose_error_z, self.pose_error_yaw

    def validate(self) -> None:
        """Raises ValueError on settings that cannot work."""
        variants.variant(self.part, self.layout, self.block)
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        if not 0.0 < self.start_height <= 0.05:
            raise ValueError(f"start_height must be in (0, 0.05] m, got {self.start_height}")
        if self.init_xy_range * np.sqrt(2) >= self.workspace_radius:
            raise ValueError("init_xy_range puts initial poses outside the workspace")
        if not 0.0 <= self.init_yaw_range < MAX_YAW:
            raise ValueError(f"init_yaw_range must be in [0, pi/4), got {self.init_yaw_range}")
        for name in POSE_ERROR_FIELDS:
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if 2 * max(self.pose_error_xy, self.block_pose_error_xy) * np.sqrt(2) >= (
            self.workspace_radius - self.init_xy_range * np.sqrt(2)
        ):
            raise ValueError("the pose errors' two-sigma bound leaves no room in the workspace")


def default_config() -> InsertionConfig:
    """Part 1 on layout 1 with two 64x64 cameras, starting 20 mm above the board."""
    return InsertionConfig()


def shaped_reward(
    pos_err: jax.Array,
    yaw_err: jax.Array,
    success: jax.Array,
    failure: jax.Array,
    config: InsertionConfig,
) -> jax.Array:
    """``-tanh(|dp| / pos_scale + |dyaw| / rot_scale) + bonus * success - penalty * failure``.

    Args:
      pos_err: [...] TCP distance to the insertion position, metres.
      yaw_err: [...] yaw error, radians (sign ignored).
      success: [...] 1.0 where inserted.
      failure: [...] 1.0 where the workspace was left or the force limit exceeded.
      config: the reward constants.
    """
    e = pos_err / config.reward_pos_scale + jnp.abs(yaw_err) / config.reward_rot_scale
    return -jnp.tanh(e) + config.success_bonus * success - config.failure_penalty * failure


def outcome(
    rel_pose: jax.Array, force: jax.Array, config: InsertionConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Success, workspace exit and force excess (float 0/1 each) of a relative pose.

    Args:
      rel_pose: [6] TCP pose relative to the insertion pose (``proprio``).
      force: [6] contact wrench (``force`` observation).
      config: the thresholds.
    """
    xy = jnp.linalg.norm(rel_pose[:2])
    yaw = jnp.abs(wrap_angle(rel_pose[5]))
    success = (
        (rel_pose[2] <= config.success_depth_tol)
        & (xy <= config.success_xy_tol)
        & (yaw <= config.success_yaw_tol)
    )
    left = (xy > config.workspace_radius) | (yaw > MAX_YAW + 1e-3)
    too_hard = jnp.linalg.norm(force[:3]) > config.force_limit
    return success.astype(jnp.float32), left.astype(jnp.float32), too_hard.astype(jnp.float32)


class Insertion(MjxEnv):
    """Through-hole insertion as a brax ``Env`` over an MJX model (unbatched).

    ``model`` (brax's ``sys``) may be swapped for a batched model, e.g. ``stack_models`` of
    several layouts, by brax's ``DomainRandomizationVmapWrapper``.
    """

    def __init__(self, config: InsertionConfig | None = None):
        self.config = config or default_config()
        self.config.validate()
        c = self.config
        self.object_spec, self.board_spec = variants.variant(c.part, c.layout, c.block)
        self.init_sim(build_mj_model(c), c.control_dt, CAMERA_NAMES, c.height, c.width, c.render)
        self._qadr = np.asarray(
            [self.mj_model.jnt_qposadr[self.mj_model.joint(j).id] for j in JOINTS]
        )
        self._vadr = np.asarray(
            [self.mj_model.jnt_dofadr[self.mj_model.joint(j).id] for j in JOINTS]
        )
        s = self.mj_model.sensor
        self._force_adr = int(self.mj_model.sensor_adr[s("ft_force").id])
        self._torque_adr = int(self.mj_model.sensor_adr[s("ft_torque").id])
        self.insert_depth = float(self.board_spec.insert_depth)
        # The insertion pose as (x, y, z, roll, pitch, yaw) in the world frame.
        self.target_pose = jnp.asarray([0.0, 0.0, -self.insert_depth, 0.0, 0.0, 0.0])
        self.action_scale = jnp.asarray(ACTION_SCALE, jnp.float32)
        self.stiffness = np.asarray(self.mj_model.actuator_gainprm[:, 0])  # [4] kp per axis

    # -- brax Env API -----------------------------------------------------------------

    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        sizes: dict[str, tuple[int, ...]] = {}
        if self.config.render:
            sizes["rgb"] = (len(CAMERA_NAMES), self.config.height, self.config.width, 3)
        sizes.update(proprio=(6,), twist=(6,), force=(6,))
        return sizes

    @property
    def action_size(self) -> int:
        return 4

    def reset(self, rng: jax.Array) -> State:
        """An episode from ``config.start_height`` (distributions in ``sample_init``)."""
        return self.reset_at(rng, jnp.asarray(self.config.start_height, jnp.float32))

    def reset_at(self, rng: jax.Array, start_height: jax.Array) -> State:
        """An episode with the lead tips ``start_height`` metres above the board.

        ``start_height`` may be traced, so a curriculum can vmap it per episode.
        """
        key_init, key_var = jax.random.split(rng)
        tool_q = self.sample_init(key_init, start_height)
        info = {
            "variation": self.default_variation(key_var),
            "target_pose": self.target_pose,
            # Its own stream, so the initial poses and looks are those of the exact model.
            "pose_error": self.sample_pose_error(jax.random.fold_in(rng, 7)),
            "start_height": jnp.asarray(start_height, jnp.float32),
            "step": jnp.zeros((), jnp.int32),
        }
        return self.state_at(tool_q, info)

    def state_at(self, tool_q: jax.Array, info: dict[str, Any]) -> State:
        """A resting state with TCP at ``tool_q`` [4] = (x, y, z, yaw), target = pose."""
        qpos = jnp.zeros(self.mj_model.nq).at[self._qadr].set(tool_q)
        data = mjx.make_data(self.model).replace(qpos=qpos, ctrl=tool_q)
        data = mjx.forward(self.model, data)
        return self._finish(data, info, done=jnp.zeros(()), prev_done=jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        """Moves the target pose by ``action`` (see module doc) for one control step."""
        data = state.pipeline_state
        data = self.advance(data.replace(ctrl=self.target_from_action(data.ctrl, action)))
        info = dict(state.info, step=state.info["step"] + 1)
        return self._finish(data, info, done=state.done, prev_done=state.done)

    # -- pieces -----------------------------------------------------------------------

    def sample_init(self, key: jax.Array, start_height: jax.Array) -> jax.Array:
        """Initial TCP (x, y, z, yaw) [4]: xy ~ U(-init_xy_range, init_xy_range)^2,
        yaw ~ U(-init_yaw_range, init_yaw_range), z = start_height (board top is z = 0)."""
        k_xy, k_yaw = jax.random.split(key)
        c = self.config
        xy = jax.random.uniform(k_xy, (2,), minval=-c.init_xy_range, maxval=c.init_xy_range)
        yaw = jax.random.uniform(k_yaw, (1,), minval=-c.init_yaw_range, maxval=c.init_yaw_range)
        return jnp.concatenate([xy, jnp.reshape(start_height, (1,)), yaw])

    def sample_pose_error(self, key: jax.Array) -> jax.Array:
        """The episode's target-pose estimation error (dx, dy, dz, dyaw) [4] (module doc).

        ``dx, dy ~ N(0, sigma_xy^2)``, ``dz ~ N(0, sigma_z^2)``, ``dyaw ~ N(0, sigma_yaw^2)``,
        each truncated at two sigma; the sigmas are the variant's (``pose_error_std``).
        """
        sigma_xy, sigma_z, sigma_yaw = self.config.pose_error_std
        sigma = np.asarray([sigma_xy, sigma_xy, sigma_z, sigma_yaw], np.float32)
        z = jax.random.truncated_normal(key, -2.0, 2.0, (4,))  # N(0, 1) within two sigma
        # A zero sigma gives +0 exactly (not z * 0, which is -0 for z < 0), so the exact
        # pose stream is the true relative pose bit for bit.
        return jnp.where(sigma > 0, z * sigma, 0.0)

    def observed_pose(self, rel_pose: jax.Array, pose_error: jax.Array) -> jax.Array:
        """``proprio``: the TCP pose [6] relative to the estimated insertion pose, the true
        one moved by ``pose_error`` (dx, dy, dz, dyaw): ``rel_pose`` less the error, yaw
        wrapped. A zero error returns ``rel_pose`` bit for bit."""
        e = pose_error
        observed = rel_pose - jnp.stack([e[0], e[1], e[2], 0.0, 0.0, e[3]])
        return observed.at[5].set(wrap_angle(observed[5]))

    def target_from_action(self, ctrl: jax.Array, action: jax.Array) -> jax.Array:
        """New target pose [4] after ``action`` [4] from target ``ctrl`` [4]; the yaw
        target is clipped to the +-45 deg rotation limit."""
        target = ctrl + self.action_scale * jnp.clip(action, -1.0, 1.0)
        return target.at[3].set(jnp.clip(target[3], -MAX_YAW, MAX_YAW))

    def tool_q(self, data: mjx.Data) -> jax.Array:
        """TCP (x, y, z, yaw) [4] in the world frame."""
        return data.qpos[self._qadr]

    def relative_pose(self, data: mjx.Data) -> jax.Array:
        """TCP pose relative to the insertion pose [6]: (x, y, z, roll, pitch, yaw)."""
        x, y, z, yaw = self.tool_q(data)
        zero = jnp.zeros_like(x)
        return jnp.stack([x, y, z, zero, zero, wrap_angle(yaw)]) - self.target_pose

    def twist(self, data: mjx.Data) -> jax.Array:
        """TCP twist [6]: (vx, vy, vz, wx, wy, wz), workspace frame."""
        vx, vy, vz, wz = data.qvel[self._vadr]
        zero = jnp.zeros_like(vx)
        return jnp.stack([vx, vy, vz, zero, zero, wz])

    def wrench(self, data: mjx.Data) -> jax.Array:
        """Wrench [6] the world exerts on the tool, at the F/T site, sensor frame.

        MuJoCo's force/torque sensors give the wrench the parent (carriage) exerts
        on the tool; at rest that balances the contact wrench, so it is negated.
        """
        f = data.sensordata[self._force_adr : self._force_adr + 3]
        t = data.sensordata[self._torque_adr : self._torque_adr + 3]
        return -jnp.concatenate([f, t])

    def default_variation(self, key: jax.Array) -> render_lib.RenderVariation:
        """The variant's own look: geom colours of the model, default light, no camera offsets.

        Colours are read from ``model.geom_rgba`` (the scene's geoms have no
        materials), so under a batched model of several layouts each env renders
        its own layout's colours.
        """
        del key  # the nominal look is deterministic; perturbation suites sample their own
        var = render_lib.default_variation(self.mj_model, len(CAMERA_NAMES))
        rgb = jnp.asarray(self.model.geom_rgba)[:, :3].astype(jnp.float32)
        return var.replace(geom_rgb=rgb, geom_rgb2=0.6 * rgb)

    def observe(self, data: mjx.Data, info: dict[str, Any]) -> dict[str, jax.Array]:
        """Observation dict: ``rgb`` (with render), ``proprio``, ``twist``, ``force``."""
        obs: dict[str, jax.Array] = {}
        if self.config.render:
            obs["rgb"] = self.render(data, info["variation"]).rgb
        obs["proprio"] = self.observed_pose(self.relative_pose(data), info["pose_error"])
        obs["twist"] = self.twist(data)
        obs["force"] = self.wrench(data)
        return obs

    def _finish(
        self, data: mjx.Data, info: dict[str, Any], done: jax.Array, prev_done: jax.Array
    ) -> State:
        # ``data`` is at its qpos (``mjx.forward`` at a start, ``advance`` after a step):
        # poses, frames and the F/T reading all belong to the reported state.
        obs = self.observe(data, info)
        rel = self.relative_pose(data)  # the true pose: reward, success and failure
        success, left, too_hard = outcome(rel, obs["force"], self.config)
        failure = jnp.maximum(left, too_hard)
        pos_err = jnp.linalg.norm(rel[:3])
        reward = shaped_reward(pos_err, rel[5], success, failure, self.config)
        done = jnp.maximum(prev_done, jnp.maximum(success, failure))
        info = dict(info, tool_pose=rel + self.target_pose, rel_pose=rel)
        metrics = {
            "success": success,
            "left_workspace": left,
            "force_exceeded": too_hard,
            "pos_error": pos_err,
            "force_norm": jnp.linalg.norm(obs["force"][:3]),
        }
        return State(data, obs, reward, done, metrics, info)


def build_mj_model(config: InsertionConfig) -> mujoco.MjModel:
    """The MuJoCo model of a config's variant."""
    obj, board = variants.variant(config.part, config.layout, config.block)
    return mujoco.MjModel.from_xml_string(scene.build_xml(obj, board))


def stack_models(configs: list[InsertionConfig]) -> tuple[mjx.Model, mjx.Model]:
    """Batched MJX model [V] of variants that share structure, and its vmap in_axes.

    For ``brax.envs.wrappers.training.DomainRandomizationVmapWrapper``: the
    layouts of one part (or configs that differ only in non-geometric fields)
    build models of the same structure, so one compiled step serves all of them.
    Fields that differ are batched (in_axes 0), the others shared (None).

    Raises:
      ValueError: if the variants' models differ in structure.
    """
    mj_models = [build_mj_model(c) for c in configs]
    if len({(m.ngeom, m.nbody, m.njnt, m.nq) for m in mj_models}) > 1:
        raise ValueError("variants differ in structure; stack only layouts of one part")
    models = [mjx.put_model(m) for m in mj_models]
    # The geoms' bounding radii are static (numpy) in mjx.Model; share the largest,
    # which keeps the collision culling conservative for every variant.
    rbound = np.max([np.asarray(m._impl.geom_rbound_hfield) for m in models], axis=0)
    models = [m.replace(_impl=m._impl.replace(geom_rbound_hfield=rbound)) for m in models]
    ref = jax.tree.structure(models[0])
    if any(jax.tree.structure(m) != ref for m in models[1:]):
        raise ValueError("variants differ in structure; stack only layouts of one part")
    leaves = [jax.tree.leaves(m) for m in models]
    if any(
        np.shape(a) != np.shape(b) for ls in leaves[1:] for a, b in zip(leaves[0], ls, strict=True)
    ):
        raise ValueError("variants differ in array shapes; stack only layouts of one part")
    stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *models)
    axes = jax.tree.map(
        lambda *xs: 0 if any(not np.array_equal(xs[0], x) for x in xs[1:]) else None, *models
    )
    stacked = jax.tree.map(lambda s, a, m: s if a == 0 else m, stacked, axes, models[0])
    return stacked, axes
