"""Push-T's gym-pusht mechanics by hand-computed cases, and the refusals around them."""

from __future__ import annotations

import dataclasses
import pathlib
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.pusht import mechanics
from envs.pusht.env import PushT, PushTConfig
from eval import report, robustness
from lab import imitation
from lab.configs import imitation as configs

V = 0.1  # tool speed of the cases below, m/s


def _twist(block, tool, tool_vel):
    return np.asarray(mechanics.solve(*mechanics.contacts(block, tool), tool_vel))


def test_push_through_the_cog_translates_with_the_tool_plus_bias():
    # Tool under the bar's middle, 2 mm deep: the arm from the CoG (0, 45 mm) to the
    # contact (0, 0) is parallel to the normal, so no turn; the block takes the tool's
    # normal speed plus the bias speed beta (depth - slop) / dt.
    depth = 0.002
    tool = jnp.array([0.0, -mechanics.TOOL_RADIUS + depth])
    tw = _twist(jnp.zeros(3), tool, jnp.array([0.0, V]))
    bias = mechanics.BIAS_COEF * (depth - mechanics.SLOP) / mechanics.DT
    np.testing.assert_allclose(tw, [0.0, V + bias, 0.0], atol=1e-6)


def test_off_centre_push_splits_into_translation_and_turn():
    # Contact at the bar's outer edge x = 50 mm, depth under the slop (no bias): arm
    # r = (0.05, -0.045), r x n = 0.05; impulse per mass j = V / (1 + 0.05^2 / I) with
    # I = 3e-3 m^2, vy = j, w = 0.05 j / I; the contact point then moves at exactly V.
    tool = jnp.array([0.05, -mechanics.TOOL_RADIUS + 0.5 * mechanics.SLOP])
    tw = _twist(jnp.zeros(3), tool, jnp.array([0.0, V]))
    j = V / (1 + 0.05**2 / mechanics.INERTIA_PER_MASS)
    np.testing.assert_allclose(tw, [0.0, j, 0.05 * j / mechanics.INERTIA_PER_MASS], rtol=1e-5)


def test_tool_moving_away_or_apart_leaves_the_block_at_rest():
    tool = jnp.array([0.05, -mechanics.TOOL_RADIUS + 0.5 * mechanics.SLOP])
    np.testing.assert_allclose(_twist(jnp.zeros(3), tool, jnp.array([0.0, -V])), 0.0, atol=1e-9)
    far = jnp.array([0.05, -0.05])
    np.testing.assert_allclose(_twist(jnp.zeros(3), far, jnp.array([0.0, V])), 0.0, atol=1e-9)


def test_block_moves_only_while_pushed():
    """One env step: a pending twist moves the block for one 10 ms substep, then the
    cleared velocity stops it (damping 0); the tool far away follows its PD law."""
    env = PushT(PushTConfig(render=False, obs_mode="state"))
    # Jitted: compiling reset and step costs a fraction of dispatching them op by op.
    state = jax.jit(env.reset)(jax.random.key(0))
    block, tool = jnp.array([0.0, 0.0, 0.3]), jnp.array([0.2, 0.2])
    qvel = jnp.zeros(env.mj_model.nv).at[jnp.arange(3)].set(jnp.array([0.05, 0.0, 0.0]))
    data = state.pipeline_state.replace(qpos=env.qpos_from(block, tool), qvel=qvel)
    nxt = jax.jit(env.step)(state.replace(pipeline_state=data), tool)
    np.testing.assert_allclose(nxt.info["block_pose"], [0.05 * mechanics.DT, 0.0, 0.3], atol=1e-7)
    np.testing.assert_allclose(nxt.info["tool_pos"], tool, atol=1e-7)


def test_mechanics_are_a_config_field():
    assert PushTConfig().mechanics == "gym-pusht"
    assert PushT(PushTConfig(render=False, mechanics="mjx-friction")).n_substeps == 20
    assert PushT(PushTConfig(render=False)).n_substeps == 10
    with pytest.raises(ValueError, match="mechanics must be one of"):
        PushT(PushTConfig(render=False, mechanics="pymunk"))


def test_demos_of_other_mechanics_are_refused():
    env = PushT(PushTConfig(render=False))
    path = pathlib.Path("data/pusht")
    old = types.SimpleNamespace(path=path, config={"env_config": {"obs_mode": "hybrid"}})
    other = types.SimpleNamespace(path=path, config={"env_config": {"mechanics": "mjx-friction"}})
    for store in (old, other):
        with pytest.raises(ValueError, match="mechanics 'mjx-friction'.*'gym-pusht'"):
            imitation.check_mechanics(store, env)
    same = types.SimpleNamespace(path=path, config={"env_config": {"mechanics": "gym-pusht"}})
    imitation.check_mechanics(same, env)


def test_merge_refuses_outputs_of_other_mechanics():
    def part(mech):
        out = {"version": 1, "suite": "s", "task": "pusht", "episodes_per_seed": 2, "seeds": [0],
               "split": "eval", "steps": 3, "conditions": [{"name": "nominal"}],
               "runs": [{"name": "bc", "run_dir": f"/runs/{mech}", "results": {}}]}  # fmt: skip
        return out if mech is None else {**out, "mechanics": mech}

    with pytest.raises(ValueError, match="differ in mechanics"):
        report.merge_results([part("gym-pusht"), part("mjx-friction")], robustness.SAME_IN_MERGE)
    with pytest.raises(ValueError, match="differ in mechanics"):
        report.merge_results([part("gym-pusht"), part(None)], robustness.SAME_IN_MERGE)


def test_eval_mechanics_are_checked_before_training_and_tabled():
    base = configs.pusht_quick()
    bad = dataclasses.replace(base, eval=dataclasses.replace(base.eval, mechanics=("pymunk",)))
    with pytest.raises(ValueError, match="mechanics must be one of"):
        bad.validate()
    other = dataclasses.replace(base.eval, mechanics=("mjx-friction",))
    with pytest.raises(ValueError, match="--eval.mechanics is for single-task Push-T"):
        dataclasses.replace(
            base, eval=other, data=dataclasses.replace(base.data, env="hockey")
        ).validate()

    def result(success):
        stl = {"mu1": 0.0, "mu2t": 0.0, "mu2r": 0.0, "mu3": 0.0}
        return {"success_rate": success, "final_coverage": 0.5, "stl": stl}

    nominal = {**result(0.75), "mechanics": "gym-pusht"}
    assert imitation._mechanics_table(nominal) == []
    table = imitation._mechanics_table(
        {**nominal, "mechanics_variation": {"mjx-friction": result(0.25)}}
    )
    assert "| metric | gym-pusht (nominal) | mjx-friction |" in table
    assert "| success | 0.750 | 0.250 |" in table


def test_training_and_collection_take_the_mechanics_and_refuse_them_elsewhere():
    """``--data.mechanics`` steps the run's env (and its collection) under the chosen
    mechanics; tasks without mechanics refuse the flag before anything runs."""
    from lab import collect

    base = configs.pusht_quick()
    mjx = dataclasses.replace(base, data=dataclasses.replace(base.data, mechanics="mjx-friction"))
    assert imitation.make_env(mjx.validate()).config.mechanics == "mjx-friction"
    assert imitation.make_env(base).config.mechanics == "gym-pusht"
    assert imitation.collect_config(mjx, "pusht").mechanics == "mjx-friction"
    # The eval-time variation still overrides the run's own mechanics.
    assert imitation.make_env(mjx, mechanics="gym-pusht").config.mechanics == "gym-pusht"
    bad = dataclasses.replace(base, data=dataclasses.replace(base.data, mechanics="pymunk"))
    with pytest.raises(ValueError, match="mechanics must be one of"):
        bad.validate()
    hockey = dataclasses.replace(
        base, data=dataclasses.replace(base.data, env="hockey", mechanics="mjx-friction")
    )
    with pytest.raises(ValueError, match="--data.mechanics is for single-task Push-T"):
        hockey.validate()
    with pytest.raises(ValueError, match="--mechanics is for Push-T; hockey"):
        collect.env_overrides("hockey", "mjx-friction")
    assert collect.env_overrides("pusht", "") == {}
