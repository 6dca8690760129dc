"""Our Push-T against gym-pusht itself: one control step from the same states.

The noisy expert drives gym-pusht's own pymunk env; every step where the block
moves is recorded (state before, action, state after). Our env replays those
steps from the same states in one batched jitted step, and the block's one-step
displacement (of gym-pusht's 8 keypoints, 16 numbers in mm) and the tool's end
position are compared.

Frames: gym-pusht's pymunk frame is in pixels, origin at a corner, y pointing down
the rendered image; ours is in metres, origin at the workspace centre. A point maps
as x = (px - 256) / 1000, y = (py - 256) / 1000 (a translation and a scale, so the
goal (256, 256, pi/4) is ours (0, 0, pi/4) and angles are the same). pymunk's
``body.position`` is the T frame's origin and ``body.velocity`` the velocity of its
centre of gravity, which is what our gym-pusht mechanics keep in the block's qvel.
"""

from __future__ import annotations

import dataclasses

import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0; in the test extra)
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.pusht import expert as expert_lib
from envs.pusht import geometry, mechanics
from envs.pusht.env import GOAL_POSE, PushT, PushTConfig

SCALE = 1000.0  # px per metre
CENTRE = 256.0  # px of our origin
MIN_MOVE = 2e-3  # a recorded step counts when the keypoints move this far (m, norm of 16)


@dataclasses.dataclass(frozen=True)
class Steps:
    """Recorded gym-pusht steps in our frame (metres, radians), N of them."""

    block: np.ndarray  # [N, 3] pose before
    block_vel: np.ndarray  # [N, 3] CoG velocity (vx, vy, w) before
    tool: np.ndarray  # [N, 2] before
    tool_vel: np.ndarray  # [N, 2] before
    action: np.ndarray  # [N, 2] absolute target
    block_next: np.ndarray  # [N, 3] after
    tool_next: np.ndarray  # [N, 2] after


def _to_m(p) -> np.ndarray:
    return (np.asarray(p, np.float64) - CENTRE) / SCALE


def record_gym_pusht(num_episodes: int, steps: int, noise: float, seed: int) -> Steps:
    """Drives gym-pusht with our expert plus Gaussian target noise of std ``noise`` (m)
    and keeps the steps where the block moves (contact-rich ones)."""
    env = gym.make("gym_pusht/PushT-v0", obs_type="state").unwrapped
    cfg = expert_lib.ExpertConfig()
    plan = jax.jit(lambda b, t: expert_lib.expert_target(b, t, jnp.asarray(GOAL_POSE), cfg))
    rng = np.random.default_rng(seed)
    rows = []
    for ep in range(num_episodes):
        env.reset(seed=seed + ep)
        for _ in range(steps):
            block = np.array([*_to_m(env.block.position), env.block.angle])
            tool = _to_m(env.agent.position)
            target = np.asarray(
                plan(jnp.asarray(block, jnp.float32), jnp.asarray(tool, jnp.float32))
            )
            action = np.clip(target + noise * rng.standard_normal(2), -0.25, 0.25)
            before = (
                block,
                np.array([*env.block.velocity, env.block.angular_velocity * SCALE]) / SCALE,
                tool,
                np.asarray(env.agent.velocity) / SCALE,
                action,
            )
            env.step(CENTRE + SCALE * action)
            after = (
                np.array([*_to_m(env.block.position), env.block.angle]),
                _to_m(env.agent.position),
            )
            rows.append(before + after)
    cols = [np.stack(c) for c in zip(*rows, strict=True)]
    s = Steps(*cols)
    moved = np.linalg.norm(keypoints(s.block_next) - keypoints(s.block), axis=-1) > MIN_MOVE
    return Steps(*(c[moved] for c in cols))


def keypoints(pose: np.ndarray) -> np.ndarray:
    """gym-pusht's 8 keypoints (the rectangles' corners) of poses [N, 3], flat [N, 16]."""
    corners = []
    for cx, cy, hw, hh in geometry.RECTS:
        corners += [(cx - hw, cy - hh), (cx + hw, cy - hh), (cx + hw, cy + hh), (cx - hw, cy + hh)]
    c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
    pts = np.asarray(corners)
    x = pose[:, :1] + c * pts[:, 0] - s * pts[:, 1]
    y = pose[:, 1:2] + s * pts[:, 0] + c * pts[:, 1]
    return np.stack([x, y], -1).reshape(len(pose), -1)


def make_replay(env: PushT):
    """Jitted ``replay(steps) -> (block_next [N, 3], tool_next [N, 2])`` of one env step."""
    mj = env.mj_model
    dof = {n: int(mj.jnt_dofadr[mj.joint(n).id]) for n in ("block_x", "block_y", "block_yaw")}
    dof_tool = [int(mj.jnt_dofadr[mj.joint(n).id]) for n in ("tool_x", "tool_y")]
    block_dofs = jnp.asarray([dof["block_x"], dof["block_y"], dof["block_yaw"]])

    def one(key, block, block_vel, tool, tool_vel, action):
        state = env.reset(key)
        if env.config.mechanics == "gym-pusht":
            bvel = block_vel
        else:  # joint velocities of the T frame's origin: v_o = v_c + w x (o - c)
            arm = block[:2] - mechanics.cog_world(block)
            bvel = jnp.stack(
                [
                    block_vel[0] - block_vel[2] * arm[1],
                    block_vel[1] + block_vel[2] * arm[0],
                    block_vel[2],
                ]
            )
        qvel = jnp.zeros(mj.nv).at[block_dofs].set(bvel).at[jnp.asarray(dof_tool)].set(tool_vel)
        data = state.pipeline_state.replace(qpos=env.qpos_from(block, tool), qvel=qvel, ctrl=tool)
        nxt = env.step(state.replace(pipeline_state=data), action)
        return nxt.info["block_pose"], nxt.info["tool_pos"]

    batched = jax.jit(jax.vmap(one))

    def replay(s: Steps):
        keys = jax.random.split(jax.random.key(0), len(s.block))
        args = [
            jnp.asarray(a, jnp.float32)
            for a in (s.block, s.block_vel, s.tool, s.tool_vel, s.action)
        ]
        block, tool = batched(keys, *args)
        return np.asarray(block, np.float64), np.asarray(tool, np.float64)

    return replay


def agreement(s: Steps, block_next: np.ndarray, tool_next: np.ndarray) -> dict[str, float]:
    """Median relative error and direction cosine of the block's keypoint displacement,
    and the largest tool end-position error (mm)."""
    ref = keypoints(s.block_next) - keypoints(s.block)
    ours = keypoints(block_next) - keypoints(s.block)
    rel = np.linalg.norm(ours - ref, axis=-1) / np.linalg.norm(ref, axis=-1)
    cos = np.sum(ours * ref, -1) / (
        np.linalg.norm(ours, axis=-1) * np.linalg.norm(ref, axis=-1) + 1e-12
    )
    tool_mm = 1000 * np.linalg.norm(tool_next - s.tool_next, axis=-1)
    return {
        "num_steps": len(rel),
        "median_rel_error": float(np.median(rel)),
        "p90_rel_error": float(np.percentile(rel, 90)),
        "median_cos": float(np.median(cos)),
        "mean_cos": float(np.mean(cos)),
        "max_tool_error_mm": float(np.max(tool_mm)),
        "median_tool_error_mm": float(np.median(tool_mm)),
    }


@pytest.fixture(scope="module")
def recorded() -> Steps:
    return record_gym_pusht(num_episodes=4, steps=40, noise=0.01, seed=0)


def test_pymunk_constants_are_gym_pushts():
    """The constants of ``envs.pusht.mechanics`` read off a live gym-pusht env."""
    env = gym.make("gym_pusht/PushT-v0", obs_type="state").unwrapped
    env.reset(seed=0)
    assert (env.k_p, env.k_v, env.dt) == (mechanics.K_P, mechanics.K_V, mechanics.DT)
    assert env.block.mass == 1.0
    assert env.block.moment == pytest.approx(mechanics.INERTIA_PER_MASS * SCALE**2)
    np.testing.assert_allclose(
        np.asarray(env.block.center_of_gravity) / SCALE, mechanics.COG, atol=1e-9
    )
    assert all(s.friction == 0 for s in (*env.block.shapes, *env.agent.shapes))
    assert env.space.damping == 0 and env.space.iterations == mechanics.ITERATIONS
    assert env.space.collision_slop == pytest.approx(mechanics.SLOP * SCALE)
    assert env.space.collision_bias**mechanics.DT == pytest.approx(1 - mechanics.BIAS_COEF)
    assert env.agent.shapes.pop().radius == mechanics.TOOL_RADIUS * SCALE


def test_one_step_matches_gym_pusht(recorded):
    """Issue thresholds: median relative error <= 0.10, direction cosine >= 0.99 (median
    and mean), tool within 0.5 mm. Measured: errors ~1e-5, cosines 1.0, tool ~1e-4 mm."""
    assert len(recorded.block) >= 40, "too few contact-rich steps recorded"
    env = PushT(PushTConfig(render=False, obs_mode="state"))
    fig = agreement(recorded, *make_replay(env)(recorded))
    assert fig["median_rel_error"] <= 0.10, fig
    assert fig["median_cos"] >= 0.99 and fig["mean_cos"] >= 0.99, fig
    assert fig["max_tool_error_mm"] <= 0.5, fig
