"""PCB insertion: F/T vs contact force, insertion physics, reward, expert, the target-pose
estimation error, clearance per layout, variants (CPU).

One module-scoped batched rollout (one compile) serves the physics and error tests: 32
expert episodes from ``reset``, the same episodes under a policy trusting the pose stream
and (8 of them) with their error zeroed, plus scripted cases placed by hand, each env
running its own fixed action sequence. A second (``legacy_runs``) steps layouts 1 and 3 as one batched
model in the env of a run saved before the error model.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import registry
from envs.insertion import scene, variants
from envs.insertion.env import (
    POSE_ERROR_FIELDS,
    Insertion,
    InsertionConfig,
    outcome,
    shaped_reward,
    stack_models,
)
from envs.insertion.expert import make_expert
from mjxrobust import render as render_lib
from mjxrobust.rollout import episode_keys

MM = 1e-3
NUM_EXPERT = 32
# The same episodes under a policy that trusts the pose stream (``blind_push``), as an
# agent without cameras or F/T could: it steers to where the stream reads zero, then pushes.
NUM_BLIND = 32
BLIND = slice(NUM_EXPERT, NUM_EXPERT + NUM_BLIND)
# The first NUM_ZEROED expert episodes again, with the episode's pose error set to zero
# after the reset: the same physics in the same program, only the pose stream differs.
NUM_ZEROED = 8
ZEROED = slice(NUM_EXPERT + NUM_BLIND, NUM_EXPERT + NUM_BLIND + NUM_ZEROED)
T = 40
# Scripted cases: name -> (initial TCP (x, y, z, yaw), action per step until `until`, then 0).
CASES = {
    "aligned": ((0.0, 0.0, 3 * MM, 0.0), (0.0, 0.0, -1.0, 0.0), T),
    "misaligned": ((1.0 * MM, 0.0, 2 * MM, 0.0), (0.0, 0.0, -1.0, 0.0), T),
    "offset": ((0.3 * MM, 0.0, 1 * MM, 0.0), (0.0, 0.0, -1.0, 0.0), T),
    "press": ((8 * MM, 0.0, 1 * MM, 0.0), (0.0, 0.0, -1.0, 0.0), 2),
    "leave": ((12 * MM, 0.0, 5 * MM, 0.0), (1.0, 0.0, 0.0, 0.0), T),
}
CASE_ROW = {name: ZEROED.stop + i for i, name in enumerate(CASES)}


@pytest.fixture(scope="module")
def env() -> Insertion:
    return Insertion(InsertionConfig(render=False, start_height=0.02))


def _record(s):
    return {
        "success": s.metrics["success"],
        "left": s.metrics["left_workspace"],
        "force_exceeded": s.metrics["force_exceeded"],
        "done": s.done,
        "reward": s.reward,
        "proprio": s.info["rel_pose"],  # the true relative pose: the physics tests' frame
        "observed": s.obs["proprio"],
        "force": s.obs["force"],
        "twist": s.obs["twist"],
        "pos_error": s.metrics["pos_error"],
    }


def blind_push(env: Insertion, s) -> jax.Array:
    """A policy that trusts the pose stream: the TCP goes (through its target, at most 2 mm
    and 1 deg a step) to where ``proprio`` reads zero in xy and yaw, 1 mm above the
    estimated board top; once there (within 0.1 mm and 0.5 deg) it holds xy and yaw and
    pushes straight down, never lifting, until the episode ends."""
    obs = s.obs["proprio"]
    depth = env.insert_depth
    pushing = (obs[2] < depth + 0.5 * MM) | (
        (jnp.linalg.norm(obs[:2]) < 0.1 * MM) & (jnp.abs(obs[5]) < np.deg2rad(0.5))
    )
    steer = -jnp.stack([obs[0], obs[1], obs[2] - depth - 1 * MM, obs[5]]) / env.action_scale
    push = jnp.asarray([0.0, 0.0, -1.0, 0.0])
    return jnp.where(pushing, push, jnp.clip(steer, -1.0, 1.0))


@pytest.fixture(scope="module")
def runs(env):
    """Records [T, E, ...] and final states of the expert episodes and scripted cases."""
    num = ZEROED.stop + len(CASES)
    keys = episode_keys(11, "eval", 0, num)
    keys = keys.at[NUM_EXPERT : NUM_EXPERT + NUM_BLIND].set(keys[:NUM_BLIND])  # same episodes
    keys = keys.at[ZEROED].set(keys[:NUM_ZEROED])
    scripted = np.zeros((num, T, 4), np.float32)
    use_expert = np.arange(num) < ZEROED.stop
    blind = (np.arange(num) >= NUM_EXPERT) & (np.arange(num) < NUM_EXPERT + NUM_BLIND)
    zeroed = (np.arange(num) >= ZEROED.start) & use_expert
    q0 = np.zeros((num, 4), np.float32)
    for name, (q, action, until) in CASES.items():
        q0[CASE_ROW[name]] = q
        scripted[CASE_ROW[name], :until] = action
    expert = make_expert(env)

    def act(s, k, is_blind):
        return blind_push(env, s) if is_blind else expert(s, k)

    @jax.jit
    def run(keys, q0, scripted):
        states = jax.vmap(env.reset)(keys)
        placed = ~jnp.asarray(use_expert)
        data = states.pipeline_state
        qpos = jnp.where(placed[:, None], q0, data.qpos)  # the tool's 4 joints are the qpos
        ctrl = jnp.where(placed[:, None], q0, data.ctrl)
        err = jnp.where(jnp.asarray(zeroed)[:, None], 0.0, states.info["pose_error"])
        states = states.replace(
            pipeline_state=data.replace(qpos=qpos, ctrl=ctrl),
            info=dict(states.info, pose_error=err),
        )

        def step_body(s, t):
            k = jax.vmap(lambda key: jax.random.fold_in(key, t))(keys)
            a_true = jax.vmap(lambda s, k: act(s, k, False))(s, k)
            a_blind = jax.vmap(lambda s, k: act(s, k, True))(s, k)
            a = jnp.where(jnp.asarray(blind)[:, None], a_blind, a_true)
            a = jnp.where(use_expert[:, None], a, scripted[:, t])
            s = jax.vmap(env.step)(s, a)
            return s, _record(s)

        return jax.lax.scan(step_body, states, jnp.arange(T))

    final, rec = run(keys, q0, scripted)
    return jax.tree.map(np.asarray, final), jax.tree.map(np.asarray, rec)


def _row(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


# -- physics ----------------------------------------------------------------------------


def test_static_press_force_matches_contact_force(env, runs):
    final, rec = runs
    i = CASE_ROW["press"]
    data = final.pipeline_state
    z, z_cmd = data.qpos[i, 2], data.ctrl[i, 2]
    # At rest on the flat board the spring force kp * (z - z_cmd) (commanded 3 mm into the
    # board, tips resting at z ~ 0) is what the board pushes back with: ~2 N/mm * 3 mm = 6 N.
    spring = env.stiffness[2] * (z - z_cmd)
    assert abs(z) < 0.05 * MM and spring == pytest.approx(6.0, rel=0.02)
    fx, fy, fz = final.obs["force"][i, :3]
    # The stiff soft contact (solref 4 ms at a 2 ms step) chatters by ~1 % at rest: each
    # reading within 2 % of the spring force, their mean within 1 %.
    readings = rec["force"][-5:, i, 2]
    np.testing.assert_allclose(readings, spring, rtol=0.02)
    assert readings.mean() == pytest.approx(spring, rel=0.01)
    assert abs(fx) < 0.01 and abs(fy) < 0.01
    # Oracle: CPU MuJoCo's constraint solve at the same state; sum of contact normal
    # forces (contact frame x is the normal) projected on world z.
    m, d = env.mj_model, mujoco.MjData(env.mj_model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = data.qpos[i], data.qvel[i], data.ctrl[i]
    mujoco.mj_forward(m, d)
    total = np.zeros(3)
    for c in range(d.ncon):
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, c, f6)
        total += d.contact[c].frame.reshape(3, 3).T @ f6[:3]
    assert d.ncon >= 2  # both leads on the board
    # (the sign of a contact's force follows its geom order; the magnitudes are compared)
    assert abs(total[2]) == pytest.approx(spring, rel=0.02)
    assert abs(total[2]) == pytest.approx(fz, rel=0.03)


def test_aligned_part_inserts_straight_down(runs):
    _, rec = runs
    i = CASE_ROW["aligned"]
    success = rec["success"][:, i]
    assert success.max() == 1.0
    first = int(np.argmax(success > 0))
    # 3 mm above the board, 2 mm a step down, insertion pose 2 mm below the top: ~3 steps.
    assert first <= 5
    assert rec["done"][first, i] == 1.0 and rec["done"][-1, i] == 1.0
    # No contact on the way through the holes (clearance 0.15 mm each side).
    assert np.abs(rec["force"][: first + 1, i, :3]).max() < 1.0


def test_misaligned_part_is_blocked_and_force_terminates(runs, env):
    _, rec = runs
    i = CASE_ROW["misaligned"]
    # 1 mm off: the lead tips (r 0.3 mm) land on the board beside the holes (half side 0.45 mm).
    assert rec["success"][:, i].max() == 0.0
    assert rec["proprio"][:, i, 2].min() + env.insert_depth > -0.05 * MM  # never below the top
    fz = rec["force"][:, i, 2]
    assert fz.max() > env.config.force_limit  # the target keeps descending, 4 N a step
    first = int(np.argmax(rec["force_exceeded"][:, i] > 0))
    assert np.linalg.norm(rec["force"][first, i, :3]) > env.config.force_limit
    assert rec["done"][first, i] == 1.0 and rec["done"][:first, i].max() == 0.0
    assert rec["reward"][first, i] < -env.config.failure_penalty + 1e-3


def test_offset_lead_meets_the_hole_edge_with_lateral_force(runs):
    _, rec = runs
    i = CASE_ROW["offset"]
    # 0.3 mm off (beyond the 0.15 mm clearance, within lead radius + clearance): the rounded
    # lead tip hits the hole edge, which pushes the tool back towards the hole (-x)...
    fx = rec["force"][:, i, 0]
    k = int(np.argmin(fx))
    assert fx[k] < -0.1 and rec["force"][k, i, 2] > 0.0  # pushed back and up
    # MJX's sphere-box contact normal is a little off the xz plane: some Fy, much less.
    assert abs(rec["force"][k, i, 1]) < 0.5 * abs(fx[k])
    # ... and the compliant tool gives way laterally (against the hole wall, 0.15 mm off
    # the hole centre), so the lead slides in.
    assert rec["success"][:, i].max() == 1.0
    assert rec["proprio"][: k + 2, i, 0].min() < 0.16 * MM


def test_leaving_the_workspace_terminates_with_penalty(runs, env):
    _, rec = runs
    i = CASE_ROW["leave"]
    left = rec["left"][:, i]
    first = int(np.argmax(left > 0))
    assert left.max() == 1.0 and first >= 1
    rel = rec["proprio"][first, i]
    assert (
        np.linalg.norm(rel[:2]) > 15 * MM
        and np.linalg.norm(rec["proprio"][first - 1, i, :2]) <= 15 * MM
    )
    e = np.linalg.norm(rel[:3]) / 0.01 + abs(rel[5]) / np.deg2rad(15)
    assert rec["reward"][first, i] == pytest.approx(-np.tanh(e) - 100.0, abs=1e-4)
    assert rec["done"][first:, i].min() == 1.0


# -- reward and termination -------------------------------------------------------------


def test_reward_hand_numbers():
    cfg = InsertionConfig()
    # |dp| = 5 mm -> 0.5, yaw 7.5 deg -> 0.5: e = 1, r = -tanh(1) = -0.761594.
    r = shaped_reward(jnp.asarray(5 * MM), jnp.deg2rad(7.5), 0.0, 0.0, cfg)
    assert float(r) == pytest.approx(-0.761594, abs=1e-5)
    # Inserted: |dp| = 0.3606 mm -> 0.03606, yaw 1 deg -> 0.06667: 10 - tanh(0.10272) = 9.89758.
    r = shaped_reward(jnp.asarray(np.hypot(0.2, 0.3) * MM), jnp.deg2rad(1.0), 1.0, 0.0, cfg)
    assert float(r) == pytest.approx(10.0 - np.tanh(0.036056 + 1 / 15), abs=1e-5)
    assert float(r) == pytest.approx(9.89758, abs=1e-4)
    # Failure at the site itself: 0 shaping, -100.
    assert float(shaped_reward(jnp.asarray(0.0), 0.0, 0.0, 1.0, cfg)) == pytest.approx(-100.0)


def test_outcome_hand_states():
    cfg = InsertionConfig()
    zero_f = jnp.zeros(6)

    def rel(x=0.0, y=0.0, z=0.0, yaw=0.0):
        return jnp.asarray([x, y, z, 0.0, 0.0, yaw])

    def out(p, f=zero_f):
        return tuple(float(v) for v in outcome(p, f, cfg))

    assert out(rel(0.2 * MM, 0.0, 0.3 * MM)) == (1.0, 0.0, 0.0)  # tips 1.7 mm deep
    assert out(rel(z=0.6 * MM)) == (0.0, 0.0, 0.0)  # 1.4 mm deep: not yet
    assert out(rel(x=1.2 * MM)) == (0.0, 0.0, 0.0)  # deep enough but off the site
    assert out(rel(yaw=np.deg2rad(6.0))) == (0.0, 0.0, 0.0)  # yaw 6 deg > 5 deg
    assert out(rel(x=12 * MM, y=9.1 * MM, z=5 * MM)) == (0.0, 1.0, 0.0)  # r = 15.06 mm
    assert out(rel(x=12 * MM, y=8.9 * MM, z=5 * MM)) == (0.0, 0.0, 0.0)  # r = 14.94 mm
    f = jnp.asarray([18.0, 0.0, 24.1, 5.0, 5.0, 5.0])  # |F| = 30.08 N > 30 N; torques ignored
    assert out(rel(z=5 * MM), f) == (0.0, 0.0, 1.0)
    assert out(rel(z=5 * MM), f.at[2].set(23.9)) == (0.0, 0.0, 0.0)  # 29.92 N


# -- expert -----------------------------------------------------------------------------


def test_expert_success_rate(runs):
    """32 episodes of part 1 / layout 1 from 20 mm: success >= 0.9 (measured 1.0)."""
    _, rec = runs
    success = rec["success"][:, :NUM_EXPERT].max(axis=0)
    rate = float(success.mean())
    print(f"expert success rate: {rate:.3f} over {NUM_EXPERT} episodes (part 1, layout 1)")
    assert rate >= 0.9
    first = np.argmax(rec["success"][:, :NUM_EXPERT] > 0, axis=0)[success > 0]
    assert np.median(first) < 30  # yaw 1 deg a step: up to 15 steps of alignment
    assert rec["left"][:, :NUM_EXPERT].max() == 0.0
    assert rec["force_exceeded"][:, :NUM_EXPERT].max() == 0.0


def test_pose_stream_alone_inserts_only_where_the_error_fits_the_hole(runs, env):
    """The policy that trusts the pose stream (``blind_push``), in the same 32 episodes as the
    expert, inserts only where the episode's error leaves the lead centres over the holes,
    |dx|, |dy| < lead radius + clearance (0.45 mm for part 1 on layout 1), the acceptance
    model of docs/insertion.md: every episode clear of that bound by more than the policy's
    0.1 mm alignment tolerance on both axes agrees with it."""
    final, rec = runs
    err = final.info["pose_error"][BLIND]
    np.testing.assert_array_equal(err, final.info["pose_error"][:NUM_BLIND])  # same episodes
    h = env.object_spec.lead_radius + env.board_spec.clearance
    inside = (np.abs(err[:, :2]) < h - 0.1 * MM).all(axis=1)
    outside = (np.abs(err[:, :2]) > h + 0.1 * MM).any(axis=1)
    got = rec["success"][:, BLIND].max(axis=0) > 0
    true_rate = float(rec["success"][:, :NUM_EXPERT].max(axis=0).mean())
    print(
        f"success with the true pose {true_rate:.3f}, trusting the pose stream "
        f"{got.mean():.3f}; errors within the holes {inside.sum()}, beside them "
        f"{outside.sum()}, near the edge {NUM_BLIND - inside.sum() - outside.sum()}"
    )
    assert inside.sum() >= 4 and outside.sum() >= 4  # both kinds among the 32
    assert got[inside].all() and not got[outside].any()
    blocked = rec["force_exceeded"][:, BLIND].max(axis=0) > 0
    assert blocked[outside].all()  # beside the holes the push ends at the force limit
    assert got.mean() <= 0.75 * true_rate


# -- target-pose estimation error ------------------------------------------------------


def _offset(err: np.ndarray) -> np.ndarray:
    """[..., 6] pose offset of errors [..., 4] (dx, dy, dz, dyaw): the module doc's formula."""
    zero = np.zeros_like(err[..., 0])
    return np.stack([err[..., 0], err[..., 1], err[..., 2], zero, zero, err[..., 3]], -1)


def test_pose_stream_is_offset_by_exactly_the_sampled_error(runs):
    """The same episodes in the same program, with their sampled error and with it zeroed:
    at every step the stream with the error is the stream without it less (dx, dy, dz, 0,
    0, dyaw), to the bit (one float32 subtraction; yaws stay far from the wrap at pi)."""
    final, rec = runs
    err = final.info["pose_error"][:NUM_ZEROED]
    assert err.shape == (NUM_ZEROED, 4) and np.all(final.info["pose_error"][ZEROED] == 0.0)
    assert np.all(np.abs(err) > 0) and len(np.unique(err[:, 0])) == NUM_ZEROED
    exact = rec["observed"][:, ZEROED]
    np.testing.assert_array_equal(exact, rec["proprio"][:, ZEROED])  # zero error: the true pose
    assert np.abs(exact[..., 5]).max() < np.pi / 2
    np.testing.assert_array_equal(rec["observed"][:, :NUM_ZEROED], exact - _offset(err)[None])


def test_reward_success_and_physics_ignore_the_pose_error(runs):
    """The true pose decides: reward, success, failures, done, the physics and the streams
    other than the pose of episodes with their error are those of the same episodes
    without it, bit for bit (the expert acts on the true pose, so the actions agree)."""
    _, rec = runs
    for k in ("reward", "success", "left", "force_exceeded", "done", "pos_error", "proprio",
              "force", "twist"):  # fmt: skip
        np.testing.assert_array_equal(rec[k][:, :NUM_ZEROED], rec[k][:, ZEROED], err_msg=k)
    assert rec["success"][:, :NUM_ZEROED].max(axis=0).sum() == NUM_ZEROED  # not a vacuous match
    gap = np.abs(rec["observed"][:, :NUM_ZEROED] - rec["observed"][:, ZEROED])
    assert gap[..., :3].max() > 0.1 * MM  # while the pose streams differ


@pytest.fixture(scope="module")
def place(env):
    """``place(tool_q [4], pose_error [4]) -> State``: the TCP at rest at ``tool_q`` (world
    frame) in an episode whose estimation error is ``pose_error`` (one compile)."""

    @jax.jit
    def place(q, err):
        info = env.reset(jax.random.key(0)).info
        return env.state_at(q, dict(info, pose_error=err))

    return place


def test_pose_stream_hand_cases(env, place):
    """Hand-placed states: the stream reads the true pose less the error, and the reward and
    success are those of the true pose (insertion pose at (0, 0, -2 mm), yaw 0)."""
    deg = np.deg2rad
    # Inserted: TCP at (0.1, -0.05, -1.7) mm, yaw 1 deg (the leads of r 0.3 mm clear the
    # 0.45 mm half-side holes); true relative pose (0.1, -0.05, 0.3) mm, 1 deg. Error
    # (0.8, -0.6, 0.25) mm, 1.5 deg: the stream reads (-0.7, 0.55, 0.05) mm, -0.5 deg.
    s = place(jnp.asarray([0.1 * MM, -0.05 * MM, -1.7 * MM, deg(1.0)]),
              jnp.asarray([0.8 * MM, -0.6 * MM, 0.25 * MM, deg(1.5)]))  # fmt: skip
    np.testing.assert_allclose(
        s.obs["proprio"], [-0.7 * MM, 0.55 * MM, 0.05 * MM, 0, 0, deg(-0.5)], atol=1e-8
    )
    assert float(s.metrics["success"]) == 1.0 and float(s.done) == 1.0
    # |p| = sqrt(0.1^2 + 0.05^2 + 0.3^2) = 0.320156 mm -> 0.0320156; 1 deg / 15 deg = 0.0666667:
    # r = 10 - tanh(0.0986823) = 9.901636.
    assert float(s.reward) == pytest.approx(9.901636, abs=2e-5)
    # The converse: the stream reads exactly the insertion pose (which ``outcome`` would call
    # inserted) while the tips rest 0.5 mm above the board, 1.2 mm off the site: no success;
    # |p| = sqrt(1.2^2 + 2.5^2) mm = 2.773085 mm, r = -tanh(0.2773085) = -0.270412.
    s = place(
        jnp.asarray([1.2 * MM, 0.0, 0.5 * MM, 0.0]), jnp.asarray([1.2 * MM, 0.0, 2.5 * MM, 0.0])
    )
    np.testing.assert_allclose(s.obs["proprio"], np.zeros(6), atol=1e-8)
    assert float(outcome(s.obs["proprio"], s.obs["force"], env.config)[0]) == 1.0
    assert float(s.metrics["success"]) == 0.0 and float(s.done) == 0.0
    assert float(s.reward) == pytest.approx(-0.270412, abs=2e-5)
    # Yaw wraps: true yaw 44 deg, error -180 deg (a hand value beyond any sampled one) reads
    # 224 deg -> -136 deg.
    s = place(jnp.asarray([0.0, 0.0, 5 * MM, deg(44.0)]), jnp.asarray([0.0, 0.0, 0.0, deg(-180.0)]))
    assert float(s.obs["proprio"][5]) == pytest.approx(deg(-136.0), abs=1e-6)


def _truncated_std(bound: float) -> float:
    """Std of N(0, 1) truncated to [-bound, bound]: sqrt(1 - 2 b phi(b) / (2 Phi(b) - 1))."""
    phi = np.exp(-0.5 * bound**2) / np.sqrt(2 * np.pi)
    return float(np.sqrt(1.0 - 2 * bound * phi / math.erf(bound / np.sqrt(2))))


@pytest.mark.parametrize("block", [0, 1], ids=["pcb", "block"])
def test_pose_error_distribution_over_resets(env, block):
    """4000 resets (the training variant, then a block): each component of ``info["pose_error"]`` within two sigma of 0, mean
    within 0.06 sigma of 0 (about 4 standard errors: 0.88 sigma / sqrt(4000) = 0.014 sigma),
    std within 4 % of the truncated normal's 0.8796 sigma (standard error about 1 %), the
    bound reached, components uncorrelated (|r| < 0.08, about 4 standard errors)."""
    e = env if not block else Insertion(InsertionConfig(render=False, block=block))
    keys = episode_keys(3, "train", 0, 4000)
    # (Only the error and the initial pose are kept, so XLA drops the resets' physics.)
    err, q0 = jax.jit(jax.vmap(lambda k: _error_and_start(e.reset(k))))(keys)
    err, q0 = np.asarray(err, np.float64), np.asarray(q0, np.float64)
    c = e.config
    sigma_xy, sigma_z, sigma_yaw = c.pose_error_std
    if block:  # the larger, manually measured default
        assert (sigma_xy, sigma_z, sigma_yaw) == (1.0 * MM, 0.5 * MM, pytest.approx(np.deg2rad(1)))
    else:
        assert (sigma_xy, sigma_z, sigma_yaw) == (
            0.5 * MM,
            0.3 * MM,
            pytest.approx(np.deg2rad(0.5)),
        )
    sigma = np.asarray([sigma_xy, sigma_xy, sigma_z, sigma_yaw])
    z = err / sigma
    assert np.all(np.abs(z) <= 2.0 + 1e-6) and np.all(np.abs(z).max(axis=0) > 1.95)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=0.06)
    np.testing.assert_allclose(z.std(axis=0), _truncated_std(2.0), rtol=0.04)
    corr = np.corrcoef(z.T)
    assert np.abs(corr - np.eye(4)).max() < 0.08
    # Its own stream: uncorrelated with the initial pose (x, y, yaw) drawn from the same key.
    cross = np.corrcoef(np.concatenate([z, q0[:, [0, 1, 3]]], axis=1).T)[:4, 4:]
    assert np.abs(cross).max() < 0.08


def _error_and_start(state) -> tuple[jax.Array, jax.Array]:
    return state.info["pose_error"], state.pipeline_state.qpos[:4]


def test_training_and_suites_take_their_variants_errors():
    """The presets train on part 1 / layout 1 with the PCB error; the transfer suites keep
    their own: the PCB error on every layout and part, the block error on the blocks."""
    from eval.rl_robustness import SUITES
    from lab.configs.rl import PRESETS

    pcb, blk = InsertionConfig().pose_error_std, InsertionConfig(block=1).pose_error_std
    assert blk[0] > pcb[0] and blk[1] > pcb[1] and blk[2] > pcb[2]
    for name, preset in PRESETS.items():
        if name.startswith("insertion-"):
            env_cfg = preset().env
            assert (env_cfg.part, env_cfg.layout, env_cfg.block) == (1, 1, 0), name
            assert env_cfg.pose_error_std == pcb, name
    base = PRESETS["insertion-mvdeepmdp-gpoe"]().env
    for suite, (_, conditions) in SUITES.items():
        for cond, _, over in conditions:
            std = dataclasses.replace(base, **over).pose_error_std
            assert std == (blk if suite == "insertion-blocks" else pcb), cond
    with pytest.raises(ValueError, match="block_pose_error_z must be >= 0"):
        InsertionConfig(block_pose_error_z=-1e-4).validate()


# A run saved before the error model (its config.json has no pose-error field).
LEGACY_RUN = (
    pathlib.Path(__file__).resolve().parents[1]
    / "docs/results/insertion-sac-mvdeepmdp-image-h200-10min/insertion-sac/config.json"
)
# Clearance cases: (layout, y offset of the TCP from the site, metres), placed 1 mm above the
# board and pushed straight down. Part 1's leads (r 0.3 mm) meet holes of half side
# r + clearance: 0.45 mm on layout 1, 0.38 mm on layout 3. A rounded lead tip whose centre
# is over the hole slides in along the edge (test_offset_lead_...), so 0.41 mm off goes in
# on layout 1 and lands on the board on layout 3.
CLEARANCE_CASES = ((1, 0.0), (1, 0.41 * MM), (3, 0.0), (3, 0.41 * MM))
NUM_LEGACY_EPISODES = 4
T_CLEARANCE = 14


@pytest.fixture(scope="module")
def legacy_runs():
    """The legacy run's env (loaded as ``lab`` loads runs, without cameras) stepping layouts 1
    and 3 as one batched model: the clearance cases pushed down, then expert episodes on
    layout 1 from resets. ``(env, config, records [T, E, ...])``; one compile."""
    from lab import rundir
    from lab.configs import rl as rl_configs
    from lab.rl import with_model

    saved = json.loads(LEGACY_RUN.read_text())
    cls = rl_configs.ExperimentConfig
    cfg = rundir.from_json(cls, rundir.upgrade(cls, saved), rl_configs.LEGACY_VALUES)
    env = Insertion(dataclasses.replace(cfg.env, render=False))
    models, axes = stack_models([dataclasses.replace(env.config, layout=lo) for lo in (1, 3)])
    layout = [lo for lo, _ in CLEARANCE_CASES] + [1] * NUM_LEGACY_EPISODES
    which = np.asarray([(1, 3).index(lo) for lo in layout])
    sys = jax.tree.map(lambda m, a: m if a is None else m[which], models, axes,
                       is_leaf=lambda x: x is None)  # fmt: skip
    n_placed = len(CLEARANCE_CASES)
    q0 = np.zeros((len(layout), 4), np.float32)
    q0[:n_placed] = [(0.0, dy, 1 * MM, 0.0) for _, dy in CLEARANCE_CASES]
    placed = np.arange(len(layout)) < n_placed
    keys = episode_keys(5, "eval", 0, len(layout))
    expert = make_expert(env)

    def episode(sys, key, q, is_placed):
        e = with_model(env, sys)
        s = e.reset(key)  # a placed row keeps its error and look, the TCP at q
        s = e.state_at(jnp.where(is_placed, q, e.tool_q(s.pipeline_state)), s.info)

        def step_body(s, _):
            a = jnp.where(is_placed, jnp.asarray([0.0, 0.0, -1.0, 0.0]), expert(s, key))
            s = e.step(s, a)
            return s, {
                "success": s.metrics["success"],
                "force_exceeded": s.metrics["force_exceeded"],
                "observed": s.obs["proprio"],
                "proprio": s.info["rel_pose"],
                "pose_error": s.info["pose_error"],
            }

        return jax.lax.scan(step_body, s, None, length=T_CLEARANCE)[1]

    run = jax.jit(jax.vmap(episode, in_axes=(axes, 0, 0, 0)))
    rec = run(sys, keys, jnp.asarray(q0), jnp.asarray(placed))
    return env, cfg, jax.tree.map(np.asarray, rec)


def test_clearance_per_layout_decides_what_inserts(legacy_runs):
    """0.41 mm off the site, part 1 inserts through layout 1's holes and is blocked by
    layout 3's tighter ones until the force limit; centred, it inserts on both."""
    _, _, rec = legacy_runs
    assert variants.LAYOUTS[1].clearance == variants.LAYOUTS[2].clearance == 0.15 * MM
    assert variants.LAYOUTS[3].clearance == 0.08 * MM < variants.MOCKUP.clearance
    inserted = {case: rec["success"][i].max() for i, case in enumerate(CLEARANCE_CASES)}
    blocked = {case: rec["force_exceeded"][i].max() for i, case in enumerate(CLEARANCE_CASES)}
    assert inserted == {(1, 0.0): 1.0, (1, 0.41 * MM): 1.0, (3, 0.0): 1.0, (3, 0.41 * MM): 0.0}
    assert blocked[(3, 0.41 * MM)] == 1.0
    i = CLEARANCE_CASES.index((3, 0.41 * MM))
    # The tips never go below the board top (2 mm above the insertion depth, less 0.05 mm).
    assert rec["proprio"][i, :, 2].min() > 2.0 * MM - 0.05 * MM


def test_runs_from_before_the_error_model_observe_the_exact_pose(legacy_runs):
    """A run saved before the error model loads with every error at 0 (today's defaults
    would give it one), and its pose stream is the true relative pose (the stream before
    the error model) to the bit, at every step of every episode."""
    from lab import rundir

    env, cfg, rec = legacy_runs
    saved = json.loads(LEGACY_RUN.read_text())
    assert not any(k.startswith("pose_error") or "_pose_error" in k for k in saved["env"])
    assert all(getattr(cfg.env, f) == 0.0 for f in POSE_ERROR_FIELDS)
    now = rundir.from_json(type(cfg), rundir.upgrade(type(cfg), saved), {})  # no legacy values
    assert now.env.pose_error_xy == InsertionConfig().pose_error_xy > 0
    bits = np.asarray(rec["pose_error"]).view(np.uint32)
    assert not bits.any()  # +0.0 exactly
    np.testing.assert_array_equal(rec["observed"].view(np.uint32), rec["proprio"].view(np.uint32))
    episodes = slice(len(CLEARANCE_CASES), None)
    assert rec["success"][episodes].max(axis=1).sum() >= 1  # the expert rows did move and insert


# -- contract ---------------------------------------------------------------------------


def test_observation_shapes_without_render(env, runs):
    final, _ = runs
    assert env.observation_size == {"proprio": (6,), "twist": (6,), "force": (6,)}
    assert set(final.obs) == {"proprio", "twist", "force"}
    for key in ("proprio", "twist", "force"):
        assert final.obs[key].shape == (ZEROED.stop + len(CASES), 6)
        assert final.obs[key].dtype == np.float32
        assert np.all(np.isfinite(final.obs[key]))
    assert env.action_size == 4
    for key in (
        "variation",
        "target_pose",
        "tool_pose",
        "rel_pose",
        "pose_error",
        "start_height",
        "step",
    ):
        assert key in final.info
    np.testing.assert_allclose(final.info["target_pose"][0], [0, 0, -2 * MM, 0, 0, 0])


def test_reset_distribution(env):
    keys = jax.random.split(jax.random.key(0), 256)
    q = np.asarray(jax.vmap(lambda k: env.sample_init(k, 0.007))(keys))
    assert np.all(np.abs(q[:, :2]) <= 5 * MM) and q[:, :2].std() > 2 * MM  # U(-5, 5) mm: 2.9 mm
    assert np.all(np.abs(q[:, 3]) <= np.deg2rad(15)) and q[:, 3].min() < -np.deg2rad(12)
    np.testing.assert_allclose(q[:, 2], 0.007)


def test_rendered_observation_shapes_and_views():
    env = Insertion(InsertionConfig(height=16, width=16, start_height=0.005))

    @jax.jit
    def reset_and_seg(key):  # one compile for both
        s = env.reset(key)
        return s, render_lib.render(
            env.model, s.pipeline_state, env.cameras, s.info["variation"]
        ).seg

    s, seg = reset_and_seg(jax.random.key(1))
    assert env.observation_size["rgb"] == (2, 16, 16, 3)
    assert s.obs["rgb"].shape == (2, 16, 16, 3) and s.obs["rgb"].dtype == jnp.uint8
    assert s.obs["force"].shape == (6,) and s.obs["force"].dtype == jnp.float32
    seg = np.asarray(seg)
    m = env.mj_model
    part = {m.geom("part_body").id, m.geom("lead0").id, m.geom("lead1").id}
    board = {m.geom(f"board{i}").id for i in range(5)}
    for cam in range(2):  # both cameras see the part and the board around its tip
        ids = set(np.unique(seg[cam]).tolist())
        assert ids & part and ids & board


# -- variants ---------------------------------------------------------------------------


def test_every_variant_builds_and_holes_fit():
    for part in variants.PARTS:
        for layout in variants.LAYOUTS:
            e = Insertion(InsertionConfig(part=part, layout=layout, render=False))
            leads = [
                g for g in range(e.mj_model.ngeom) if e.mj_model.geom(g).name.startswith("lead")
            ]
            assert len(leads) == variants.PARTS[part].num_leads
    for block in variants.BLOCKS:
        e = Insertion(InsertionConfig(block=block, render=False))
        assert e.board_spec.clearance > max(b.clearance for b in variants.LAYOUTS.values())
    # Layout 3's tighter holes: box tiling of part 1, hole half side 0.30 + 0.08 mm.
    boxes = scene.board_boxes(variants.PARTS[1], variants.LAYOUTS[3])
    assert len(boxes) == 2 + 3  # strips below/above the row, 3 segments in the row
    assert boxes[2][3] == pytest.approx(0.38 * MM)


def test_layouts_of_one_part_stack_into_one_model():
    models, axes = stack_models([InsertionConfig(layout=lay) for lay in (1, 2, 3)])
    assert models.geom_size.shape[0] == 3 and axes.geom_size == 0
    assert axes.geom_rgba == 0 and axes.body_mass is None  # colours differ, masses shared
    with pytest.raises(ValueError, match="structure"):
        stack_models([InsertionConfig(part=1), InsertionConfig(part=2)])


def test_bad_config_and_registry():
    for bad in (dict(part=8), dict(layout=4), dict(block=7), dict(start_height=0.0)):
        with pytest.raises(ValueError):
            Insertion(InsertionConfig(render=False, **bad))
    with pytest.raises(ValueError, match="valid fields"):
        registry.make("insertion", partt=2)
    env = registry.make("insertion", render=False, part=2)
    assert isinstance(env, Insertion) and env.object_spec.num_leads == 3
    assert callable(registry.make_expert("insertion", env, hover=0.002))
