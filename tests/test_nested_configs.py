"""The policy and agent configs in sections: the flat names of earlier runs, the
migration of their ``config.json``, and ``resolve``, which fills in the imitation
policy's sizes that the env fixes and refuses a preset value that contradicts them."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import types

import pytest
import tyro

from lab import imitation, rl, rundir, runs
from lab.configs import imitation as configs
from lab.configs import rl as rl_configs
from mjxrobust import configtree
from mjxrobust.agents.imitation import config as policy_lib
from mjxrobust.agents.imitation import learner
from mjxrobust.agents.rl import config as agent_lib

# ``config.json`` of a smoke run (``python -m train.imitation smoke``) written before the
# policy's fields moved into sections: every policy field at one level.
FLAT_RUN = pathlib.Path(__file__).parent / "data" / "flat-smoke-run" / "config.json"
# The same of ``python -m train.rl rl-smoke``.
FLAT_RL_RUN = pathlib.Path(__file__).parent / "data" / "flat-rl-smoke-run" / "config.json"


def _old_run_dir(tmp_path: pathlib.Path, config: pathlib.Path = FLAT_RUN) -> pathlib.Path:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(config, run / "config.json")
    return run


def _fake_env(observation_size: dict, action_size: int):
    return types.SimpleNamespace(observation_size=observation_size, action_size=action_size)


@pytest.fixture(scope="module")
def smoke_resolved():
    """The smoke preset resolved against Push-T (hybrid: two 16 px cameras and the tip's
    position, 2-D actions), as a run records it."""
    return imitation.resolve(configs.smoke())[0]


def test_every_flat_field_of_an_old_run_has_one_place_in_the_sections():
    flat = json.loads(FLAT_RUN.read_text())["policy"]
    names = configtree.flat_names(policy_lib.PolicyConfig)
    assert set(flat) <= set(names)
    # Each leaf of today's tree is one old field, so nothing was lost or doubled.
    assert len(flat) == configtree.count_leaves(policy_lib.PolicyConfig) == 63
    assert names["lr"] == ("optim", "lr") and names["encoder_pool"] == ("encoder", "pool")
    assert names["encoder"] == ("encoder", "kind")
    assert names["representation"] == ("representation", "kind")
    assert names["head_dtype"] == ("head", "dtype") and names["num_cams"] == ("num_cams",)


def test_replace_by_flat_names_is_replace_of_the_sections():
    p = policy_lib.tiny_config("beso")
    q = p.replace(lr=3e-4, encoder="resnet18", head_dtype="bfloat16", num_cams=3)
    want = dataclasses.replace(
        p,
        num_cams=3,
        optim=dataclasses.replace(p.optim, lr=3e-4),
        encoder=dataclasses.replace(p.encoder, kind="resnet18"),
        head=dataclasses.replace(p.head, dtype="bfloat16"),
    )
    assert q == want
    with pytest.raises(TypeError, match="no field 'lrr'"):
        p.replace(lrr=1.0)


def test_an_old_flat_run_loads_as_the_preset_resolved_today(tmp_path, smoke_resolved):
    """The migration: the flat ``config.json`` of a smoke run from before the sections
    loads, nothing defaulted, as the config today's launcher resolves for that command."""
    run = _old_run_dir(tmp_path)
    cfg, defaulted = runs.load_config(run)
    assert defaulted == ()
    assert cfg == dataclasses.replace(smoke_resolved, run_dir=pathlib.Path("runs/smoke"))
    assert cfg.policy.optim.total_steps == 40 and cfg.policy.encoder.kind == "cnn"
    assert cfg.policy.encoder.pool == "spatial_softmax" and cfg.policy.head.dtype == "float32"


def test_an_old_flat_run_resumes_and_refuses_another_experiment(tmp_path, smoke_resolved):
    run = _old_run_dir(tmp_path)
    same = dataclasses.replace(smoke_resolved, run_dir=run)
    imitation.prepare_run_dir(same, write=False)  # the same experiment: resumes
    other = dataclasses.replace(same, policy=same.policy.replace(lr=5e-4))
    with pytest.raises(ValueError, match=r"policy.optim.lr: 0.001 in the run, 0.0005 now"):
        imitation.prepare_run_dir(other, write=False)


def test_resolve_fills_the_sizes_from_the_env(smoke_resolved):
    p = configs.smoke().policy
    assert (p.num_cams, p.proprio_dim, p.action_dim, p.num_tasks) == (None,) * 4
    q = smoke_resolved.policy
    assert (q.num_cams, q.proprio_dim, q.action_dim, q.num_tasks) == (2, 2, 2, 0)
    # Low-dim state: no cameras, tip and block pose (x, y, x, y, cos, sin).
    state = dataclasses.replace(configs.smoke(), obs_mode="state")
    assert configs.env_sizes(state, imitation.make_env(state)) == {
        "num_cams": 0, "proprio_dim": 6, "action_dim": 2, "num_tasks": 0,
    }  # fmt: skip
    # Image-only: the env's proprio is not observed.
    env = _fake_env({"rgb": (4, 16, 16, 3), "proprio": (8,)}, 7)
    image = dataclasses.replace(configs.smoke(), obs_mode="image")
    sizes = configs.env_sizes(image, env)
    assert sizes == {"num_cams": 4, "proprio_dim": 0, "action_dim": 7, "num_tasks": 0}


def test_resolve_refuses_a_value_that_contradicts_the_env():
    cfg = configs.smoke()
    env = _fake_env({"rgb": (2, 16, 16, 3), "proprio": (2,)}, 2)
    ok = configs.resolve(dataclasses.replace(cfg, policy=cfg.policy.replace(num_cams=2)), env)
    assert ok.policy.num_cams == 2  # a value the env agrees with stands
    bad = dataclasses.replace(cfg, policy=cfg.policy.replace(num_cams=3, action_dim=7))
    with pytest.raises(ValueError) as err:
        configs.resolve(bad, env)
    msg = str(err.value)
    assert "--policy.num-cams 3 (the env gives 2)" in msg
    assert "--policy.action-dim 7 (the env gives 2)" in msg and "pusht" in msg
    with pytest.raises(ValueError, match="needs 'rgb' observations"):
        configs.resolve(cfg, _fake_env({"proprio": (2,)}, 2))


def test_resolving_every_task_checks_that_the_tasks_agree():
    cfg = configs.smoke_multitask()
    seven = _fake_env({"rgb": (4, 16, 16, 3), "proprio": (8,)}, 7)
    one = configs.resolve(cfg, seven, cfg.task_names[0])
    assert (one.policy.num_cams, one.policy.action_dim, one.policy.num_tasks) == (4, 7, 2)
    assert configs.resolve(one, seven, cfg.task_names[1]) == one
    with pytest.raises(ValueError, match=r"--policy.num-cams 4 \(the env gives 2\).*close_laptop"):
        configs.resolve(one, _fake_env({"rgb": (2, 16, 16, 3)}, 7), cfg.task_names[1])
    three = dataclasses.replace(cfg, policy=cfg.policy.replace(num_tasks=3))
    with pytest.raises(ValueError, match=r"--policy.num-tasks 3 \(--data.tasks gives 2\)"):
        configs.resolve(three, seven)


def test_an_unresolved_policy_is_refused_before_it_is_built():
    with pytest.raises(ValueError, match=r"policy sizes \['num_cams', 'proprio_dim'"):
        learner.init(configs.smoke().policy, None)


def test_nested_flags_on_the_command_line():
    cfg = tyro.cli(
        configs.ExperimentConfig,
        default=configs.smoke(),
        args=["--policy.optim.lr", "3e-4", "--policy.encoder.kind", "resnet18",
              "--policy.representation.kind", "disentangled", "--policy.num-cams", "2"],
    )  # fmt: skip
    p = cfg.policy
    assert (p.optim.lr, p.encoder.kind, p.representation.kind, p.num_cams) == (
        3e-4, "resnet18", "disentangled", 2,
    )  # fmt: skip
    assert p.optim.total_steps == configs.smoke().policy.optim.total_steps


def test_upgrade_leaves_todays_layout_alone(smoke_resolved):
    today = rundir.as_json(smoke_resolved)
    assert rundir.upgrade(configs.ExperimentConfig, today) == today


def test_the_agent_config_keeps_every_flat_field_of_an_old_rl_run():
    flat = json.loads(FLAT_RL_RUN.read_text())["agent"]
    names = configtree.flat_names(agent_lib.SACConfig)
    assert set(flat) == set(names) and configtree.count_leaves(agent_lib.SACConfig) == 44
    # Two flat names of hidden layers, now in two sections.
    assert names["encoder_hidden_dims"] == ("encoder", "hidden_dims")
    assert names["hidden_dims"] == ("critic", "hidden_dims")
    a = agent_lib.tiny_config("none", num_envs=3, encoder_hidden_dims=(5,), hidden_dims=(7,))
    assert (a.replay.num_envs, a.encoder.hidden_dims, a.critic.hidden_dims) == (3, (5,), (7,))


def test_an_old_flat_rl_run_loads_as_the_preset_and_resumes(tmp_path):
    run = _old_run_dir(tmp_path, FLAT_RL_RUN)
    cfg = rl.load_config(run)
    assert cfg == dataclasses.replace(rl_configs.rl_smoke(), run_dir=pathlib.Path("runs/rl-smoke"))
    assert cfg.agent.encoder.fusion == "gpoe" and cfg.agent.replay.num_envs == 4
    rl.prepare_run_dir(dataclasses.replace(cfg, run_dir=run), write=False)  # resumes
    other = dataclasses.replace(cfg, run_dir=run, agent=cfg.agent.replace(lr=1e-3))
    with pytest.raises(ValueError, match=r"agent.optim.lr: 0.0003 in the run, 0.001 now"):
        rl.prepare_run_dir(other, write=False)


def test_nested_agent_flags_on_the_command_line():
    cfg = tyro.cli(
        rl_configs.ExperimentConfig,
        default=rl_configs.rl_smoke(),
        args=["--agent.replay.num-envs", "2", "--agent.encoder.fusion", "poe",
              "--agent.encoder.hidden-dims", "8", "8"],
    )  # fmt: skip
    a = cfg.agent
    assert (a.replay.num_envs, a.encoder.fusion, a.encoder.hidden_dims) == (2, "poe", (8, 8))
    assert a.critic.hidden_dims == rl_configs.rl_smoke().agent.critic.hidden_dims
