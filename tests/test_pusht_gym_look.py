"""Push-T as gym-pusht sees it: its frames, its interface, and the round trip.

The reference is gym-pusht (0.1.8) itself: its pygame canvas and its 96-px frame for
states set on its bodies (angle first, then position, so the T frame lands where we
say; ``shape.cache_bb()`` updates pymunk's cached vertices without stepping), cv2's
resize for the resampling, pygame's circle for the agent.
"""

from __future__ import annotations

import subprocess
import sys

import cv2
import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0; in the test extra)
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pygame
import pytest

from envs.pusht import geometry, look
from envs.pusht.env import PushT, PushTConfig
from eval import gym_pusht_roundtrip as rt
from mjxrobust.metrics import wrap_angle

# Pixel-consistency tolerances at 96 x 96 (measured over the 16 states below: mean
# absolute error 0.002-0.146 per channel, 0.03-0.64% of pixels differing; what differs is
# pygame's thick-line and polygon rasterisation on rotated edges, a pixel at 512 px).
MAX_MAE = 0.5
MAX_DIFFERING = 0.02


@pytest.fixture(scope="module")
def gym_env():
    env = gym.make("gym_pusht/PushT-v0", obs_type="pixels_agent_pos").unwrapped
    env.reset(seed=0)
    return env


def gym_frames(env, block: np.ndarray, tool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """gym-pusht's 512-px canvas and its 96-px observation frame at our state (m)."""
    env.block.angle = float(block[2])
    env.block.position = tuple(look.to_pixels(np.asarray(block[:2], np.float64)))
    env.agent.position = tuple(look.to_pixels(np.asarray(tool, np.float64)))
    for shape in env.space.shapes:
        shape.cache_bb()
    screen = env._draw()
    canvas = np.transpose(np.array(pygame.surfarray.pixels3d(screen)), (1, 0, 2))
    return canvas, env._get_img(screen, 96, 96)


def states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random block poses and tool positions, a quarter with the tool touching the block
    (drawn over it, as gym-pusht draws its agent last) and one block against a wall."""
    rng = np.random.default_rng(seed)
    blocks = np.concatenate(
        [rng.uniform(-0.15, 0.15, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1
    ).astype(np.float32)
    tools = rng.uniform(-0.2, 0.2, (n, 2)).astype(np.float32)
    for i in range(n // 4):  # the tool's centre 15 mm off the stem's end
        end = geometry.to_world(jnp.asarray(blocks[i]), jnp.asarray([[0.0, 0.135]]))[0]
        tools[i] = np.asarray(end)
    blocks[-1] = (-0.2, 0.22, 0.0)  # the bar 4 px into the bottom wall's band
    return blocks, tools


@pytest.fixture(scope="module")
def look_env():
    return PushT(PushTConfig(look="gym-pusht", obs_mode="image"))


@pytest.fixture(scope="module")
def frame_fn(look_env):
    return jax.jit(jax.vmap(look_env.gym_pusht_frame))


def test_resize_is_cv2s():
    """Our resize equals cv2.resize (INTER_LINEAR, uint8) bit for bit."""
    img = np.random.default_rng(0).integers(0, 256, (512, 512, 3)).astype(np.uint8)
    for h, w in ((96, 96), (84, 84), (64, 96)):
        ours = np.asarray(look.resize_like_cv2(jnp.asarray(img), h, w))
        np.testing.assert_array_equal(ours, cv2.resize(img, (w, h)))


@pytest.mark.parametrize("radius", sorted(look.CIRCLE_SPANS))
def test_circle_is_pygames(radius):
    surf = pygame.Surface((64, 64))
    surf.fill((0, 0, 0))
    pygame.draw.circle(surf, (255, 255, 255), (32, 32), radius, 0)
    ref = np.transpose(pygame.surfarray.pixels3d(surf)[..., 0], (1, 0)) > 0
    yy, xx = np.mgrid[0:64, 0:64]
    px = jnp.asarray(np.stack([xx, yy], -1), jnp.float32)
    ours = np.asarray(look._in_circle(px, jnp.asarray([[32.0, 32.0]]), radius)[..., 0])
    np.testing.assert_array_equal(ours, ref)


def test_frames_match_gym_pusht(gym_env, look_env, frame_fn):
    """The same states drawn by gym-pusht and by our env: per frame, the mean absolute
    error (per channel, 0-255) and the fraction of pixels differing in any channel."""
    blocks, tools = states(16, seed=1)
    qpos = jax.vmap(look_env.qpos_from)(jnp.asarray(blocks), jnp.asarray(tools))
    ours = np.asarray(frame_fn(qpos)).astype(int)
    assert ours.shape == (16, 96, 96, 3)
    for i in range(16):
        _, ref = gym_frames(gym_env, blocks[i], tools[i])
        err = np.abs(ours[i] - ref)
        mae, differing = err.mean(), np.any(err > 0, -1).mean()
        assert mae <= MAX_MAE and differing <= MAX_DIFFERING, (i, mae, differing)


def test_canvas_matches_gym_pusht(gym_env):
    """The 512-px canvas itself: all but a few hundred pixels (edges) are the same
    colour, and every colour is one of gym-pusht's."""
    blocks, tools = states(4, seed=2)
    yy, xx = np.mgrid[0:512, 0:512]
    grid = jnp.asarray(np.stack([xx, yy], -1), jnp.float32)
    paint = jax.jit(look.paint)
    for b, t in zip(blocks, tools, strict=True):
        ref, _ = gym_frames(gym_env, b, t)
        ours = np.asarray(paint(grid, jnp.asarray(b), jnp.asarray(t)))
        assert np.any(ours != ref, -1).mean() < 0.004
        assert {tuple(c) for c in ours.reshape(-1, 3)} <= {tuple(c) for c in ref.reshape(-1, 3)}


def test_windowed_draw_is_the_whole_canvas():
    """``draw`` paints the block and the agent only in windows around them: the frame is
    the resize of ``paint`` over the whole canvas, to the bit, also where the windows
    meet the canvas' edges."""
    blocks, tools = states(6, seed=5)
    blocks[0], tools[0] = (0.2, -0.25, 1.0), (-0.255, 0.255)  # at the corners
    yy, xx = np.mgrid[0:512, 0:512]
    grid = jnp.asarray(np.stack([xx, yy], -1), jnp.float32)

    @jax.jit
    def both(b, t):
        whole = look.resize_like_cv2(look.paint(grid, b, t).astype(jnp.uint8), 96, 96)
        return look.draw(b, t, 96, 96), whole

    for b, t in zip(blocks, tools, strict=True):
        ours, whole = both(jnp.asarray(b), jnp.asarray(t))
        np.testing.assert_array_equal(ours, whole)


def test_gym_pusht_interface(gym_env):
    """``interface="gym-pusht"``: gym-pusht's reset seen through our reset_to_state gives
    its ``agent_pos`` and (within the frame tolerance) its pixels; an action is a target
    in its pixel frame; the observation after a step is the frame and the pixel
    position of the state reached."""
    env = PushT(PushTConfig(look="gym-pusht", interface="gym-pusht", obs_mode="image"))
    assert env.observation_size == {"pixels": (96, 96, 3), "agent_pos": (2,)}
    obs, _ = gym_env.reset(seed=3)
    block = np.array([*look.from_pixels(np.asarray(gym_env.block.position)), gym_env.block.angle])
    tool = look.from_pixels(np.asarray(gym_env.agent.position))
    action_px = jnp.asarray([300.0, 200.0])

    @jax.jit
    def start_and_step(block, tool):
        state = env.reset_to_state(jax.random.key(0), block, tool)
        return state, env.step(state, action_px)

    state, nxt = start_and_step(block, tool)
    assert state.obs["pixels"].dtype == jnp.uint8 and state.obs["pixels"].shape == (96, 96, 3)
    np.testing.assert_allclose(state.obs["agent_pos"], obs["agent_pos"], atol=1e-3)
    err = np.abs(np.asarray(state.obs["pixels"]).astype(int) - obs["pixels"])
    assert err.mean() <= MAX_MAE and np.any(err > 0, -1).mean() <= MAX_DIFFERING
    qpos = state.pipeline_state.qpos
    np.testing.assert_allclose(env.target_from_action(qpos, action_px), [0.044, -0.056], atol=1e-6)
    np.testing.assert_allclose(env.action_from_target(qpos, jnp.asarray([0.044, -0.056])),
                               action_px, rtol=1e-6)  # fmt: skip
    assert not np.allclose(nxt.info["tool_pos"], tool, atol=1e-3)  # the tool moved
    np.testing.assert_allclose(
        nxt.obs["agent_pos"], look.to_pixels(nxt.info["tool_pos"]), atol=1e-3
    )
    np.testing.assert_array_equal(nxt.obs["pixels"], env.gym_pusht_frame(nxt.pipeline_state.qpos))


def test_contract_of_the_gym_pusht_interface():
    from envs import contract

    c = contract.contract("pusht-gym-look", interface="gym-pusht", obs_mode="image")
    assert c["observation"]["pixels"]["shape"] == [96, 96, 3]
    assert c["observation"]["pixels"]["dtype"] == "uint8"
    assert c["observation"]["agent_pos"]["shape"] == [2]
    assert (
        c["action"]["range"] == [0, 512] and "gym-pusht's 512 x 512 frame" in c["action"]["units"]
    )
    native = contract.contract("pusht-gym-look")
    assert native["observation"]["rgb"]["shape"] == [1, 96, 96, 3]
    assert native["action"]["range"] == [-0.256, 0.256] and native["action"]["units"] == "metres"


def test_interface_needs_the_look():
    with pytest.raises(ValueError, match="look='gym-pusht'"):
        PushT(PushTConfig(interface="gym-pusht"))
    with pytest.raises(ValueError, match="look must be one of"):
        PushT(PushTConfig(look="pygame"))


def test_pose_from_pixels(frame_fn, look_env):
    """The perception expert's pose read-out on our frames: within about a millimetre
    and a degree (median), a few at worst, when the tool does not overlap the block."""
    blocks, tools = states(32, seed=4)
    tools[:] = (0.24, 0.24)  # out of the way
    qpos = jax.vmap(look_env.qpos_from)(jnp.asarray(blocks[:-1]), jnp.asarray(tools[:-1]))
    est = np.asarray(jax.vmap(rt.pose_from_pixels)(frame_fn(qpos)))
    pos = 1000 * np.linalg.norm(est[:, :2] - blocks[:-1, :2], axis=-1)
    rot = np.degrees(np.abs(np.asarray(wrap_angle(jnp.asarray(est[:, 2] - blocks[:-1, 2])))))
    assert np.median(pos) < 2.0 and np.median(rot) < 2.0, (pos, rot)
    assert pos.max() < 8.0 and rot.max() < 8.0, (pos, rot)


def test_roundtrip_short():
    """Two short episodes in both simulators from gym-pusht's starts: the same per-episode
    figures' shapes, and nearly the same coverage (same policy, same physics)."""
    out = rt.roundtrip(rt.RoundTripConfig(episodes=2, steps=15), progress=False)
    for name in ("gym_pusht", "ours"):
        r = out[name]
        assert len(r["per_episode"]["max_coverage"]) == 2 and r["episodes_per_s"] > 0
    diff = np.abs(
        np.asarray(out["gym_pusht"]["per_episode"]["max_coverage"])
        - np.asarray(out["ours"]["per_episode"]["max_coverage"])
    )
    assert diff.max() < 0.05, out
    assert set(out["paired"]) == {"success_cov95", "success_2cm_10deg"}


def test_chunk_policy_schedule():
    """A trained chunk policy on gym-pusht's interface, with a fake ``act_fn`` whose
    chunk says what it saw: action h = (h mm, oldest proprio x of the window). Every
    Ta = 2 steps it is called on the last To = 2 observations (the first repeated), the
    steps execute actions To-1 .. To-1+Ta-1, and a delta becomes a pixel target from
    the agent's position at that step."""

    def act_fn(history, key):
        del key
        h = jnp.arange(5, dtype=jnp.float32)
        return jnp.stack([h / 1000, jnp.full(5, history["proprio"][0, 0])], -1)

    spec = rt.ChunkSpec(obs_horizon=2, pred_horizon=5, action_horizon=2)
    policy = rt.chunk_policy(act_fn, spec, 2, "hybrid", "delta", name="fake")
    pixels = jnp.zeros((1, 8, 8, 3), jnp.uint8)
    positions = [jnp.asarray([[100.0 + 10 * t, 256.0]]) for t in range(5)]
    carry = policy.init(pixels, positions[0])
    got = []
    for t in range(5):
        carry, target = policy.act(carry, pixels, positions[t], jax.random.key(t))
        got.append(np.asarray(target[0]))
    # Calls at t = 0 (window: obs 0, obs 0), 2 (obs 1, 2) and 4 (obs 3, 4); step t runs
    # action 1 + t % 2 of the last call: x += 1 or 2 mm, y += 1000 * oldest x (m).
    oldest = {0: 0, 1: 0, 2: 1, 3: 1, 4: 3}
    for t in range(5):
        x_m = (positions[oldest[t]][0, 0] - 256.0) / 1000
        want = [positions[t][0, 0] + 1 + t % 2, 256.0 + 1000 * x_m]
        np.testing.assert_allclose(got[t], want, atol=1e-3, err_msg=f"step {t}")


@pytest.mark.slow
def test_roundtrip_of_a_trained_run(tmp_path):
    """``train.imitation smoke`` on ``pusht-gym-look`` (one camera drawn as gym-pusht
    draws it, 16 px), then that run through the round trip (``--run-dir``): its frames
    are gym-pusht's at the run's size, and both simulators give nearly the same
    coverage over a short episode."""
    run_dir, demos = tmp_path / "run", tmp_path / "demos"
    subprocess.run(
        [sys.executable, "-m", "train.imitation", "smoke", "--data.env", "pusht-gym-look",
         "--policy.num-cams", "1", "--data.demos", str(demos), "--run-dir", str(run_dir),
         "--eval.episodes", "0"],
        check=True, capture_output=True,
    )  # fmt: skip
    out = rt.roundtrip(rt.RoundTripConfig(run_dir=run_dir, episodes=1, steps=12), progress=False)
    assert out["size"] == 16 and out["policy"].startswith("run")
    gap = abs(
        out["gym_pusht"]["per_episode"]["max_coverage"][0]
        - out["ours"]["per_episode"]["max_coverage"][0]
    )
    assert gap < 0.05, out


def test_expert_acts_from_inside_the_block():
    """gym-pusht's reset can put the agent inside the block (seed 100006: 6.9 mm deep);
    the signed distance's gradient there is the inward depth's, and the expert's
    target is finite (it was NaN: the norm of a zero vector in the outside term)."""
    from envs.pusht import expert as expert_lib
    from envs.pusht.env import GOAL_POSE

    inside = jnp.asarray([0.03, 0.001])  # in the bar, 1 mm above its outer edge
    grad = jax.grad(lambda p: geometry.signed_distance(p[None])[0])(inside)
    np.testing.assert_allclose(grad, [0.0, -1.0], atol=1e-6)
    block = jnp.asarray([-0.17527877, 0.07932672, -1.84827022])
    tool = look.from_pixels(jnp.asarray([168.0, 302.0]))
    assert float(geometry.signed_distance(geometry.to_local(block, tool[None]))[0]) < -0.005
    target = expert_lib.expert_target(
        block, tool, jnp.asarray(GOAL_POSE), expert_lib.ExpertConfig()
    )
    assert np.all(np.isfinite(np.asarray(target))), target
