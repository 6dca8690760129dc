"""LIBERO's evaluation suites (``lab.suites``: ``libero-spatial``, ``libero-object``,
``libero-goal``, ``libero-mask``), the stand-ins' rename (``envs.registry.RENAMED``) and
the ``libero-<suite>-<method>`` presets. No env is stepped: the suites are built on
envs without cameras rendered, and the masks are applied to hand-made frames."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import registry
from envs.tabletop import boxplace
from envs.tabletop import libero_env as le
from envs.tabletop import libero_scene as ls
from eval import robustness
from lab import imitation, suites
from lab.configs import imitation as configs
from lab.configs.imitation import PRESETS, ExperimentConfig
from mjxrobust import perturb

SUITE_NAMES = ("libero-spatial", "libero-object", "libero-goal")
LIBERO_NAMES = tuple(f"{s}-{i:02d}" for s in SUITE_NAMES for i in range(10))


@pytest.fixture(scope="module")
def libero_envs():
    """Every one of the 30 LIBERO envs, no rendering (the suites read names only)."""
    return {name: registry.make(name, render=False) for name in LIBERO_NAMES}


def test_each_libero_suite_is_its_ten_tasks_in_liberos_order(libero_envs):
    assert set(suites.LIBERO_SUITE_TASKS) == set(SUITE_NAMES) <= set(suites.names())
    for name in SUITE_NAMES:
        members = suites.suite_tasks(name)
        assert members == tuple(f"{name}-{i:02d}" for i in range(10))
        # LIBERO's task order: task i of the suite is the file of bddl.SUITE_TASKS' i.
        assert [ls.TASKS[t].index for t in members] == list(range(10))
        for task in members:
            suite = suites.make_suite(name, libero_envs[task])
            assert suite.task == task and suite.condition_names == ["nominal"]
            assert suite.conditions[0].mask is None and not suite.has_masks
    assert suites.suite_tasks("libero-mask") is None  # any of the 30


def test_a_libero_suite_refuses_tasks_of_another(libero_envs):
    with pytest.raises(ValueError, match="libero-spatial's ten tasks.*not 'libero-goal-03'"):
        suites.make_suite("libero-spatial", libero_envs["libero-goal-03"])
    stand_in = registry.make("boxplace_goal_cheese_plate", render=False)
    for name in (*SUITE_NAMES, "libero-mask"):
        with pytest.raises(ValueError, match="is for LIBERO's tasks.*use boxplace-mask"):
            suites.make_suite(name, stand_in)
    with pytest.raises(ValueError, match="is for the box pick-and-place.*use libero-mask"):
        suites.make_suite("boxplace-mask", libero_envs["libero-object-07"])
    with pytest.raises(ValueError, match="a LIBERO task: use libero-mask"):
        suites.make_suite("colosseum-mask", libero_envs["libero-object-07"])
    # LIBERO's two cameras, in their order, or no LIBERO suite.
    wrist_only = registry.make("libero-object-07", render=False, cameras=("wrist",))
    with pytest.raises(ValueError, match="needs the LIBERO cameras"):
        suites.make_suite("libero-mask", wrist_only)


def test_libero_mask_on_every_task_drops_the_camera_it_names(libero_envs):
    """Nominal, agent view dropped, eye-in-hand dropped on each of the 30; the masks put
    through ``perturb`` blank exactly that camera of a hand-made frame pair."""
    for task, env in libero_envs.items():
        suite = suites.make_suite("libero-mask", env)
        assert suite.task == task and env.camera_names == ("front", "wrist")
        assert suite.condition_names == ["nominal", "mask:front", "mask:wrist"]
        assert [c.mask for c in suite.conditions] == [None, (0.0, 1.0), (1.0, 0.0)]
    frames = {"rgb": jnp.full((2, 4, 4, 3), 200, jnp.uint8)}  # [C, H, W, 3]: both lit
    base = libero_envs["libero-goal-00"].default_variation(jax.random.PRNGKey(0))
    kept = {"nominal": (True, True), "mask:front": (False, True), "mask:wrist": (True, False)}
    for cond in suite.conditions:
        _, mask, scale = cond.sample(jax.random.PRNGKey(1), base, 2)
        faults = perturb.CameraFaults(
            mask=mask, noise_scale=scale, key=jax.random.key(2), step=jnp.int32(0)
        )
        rgb = np.asarray(perturb.perturb_observation(frames, faults)["rgb"])
        assert tuple(bool((rgb[c] == 200).all()) for c in range(2)) == kept[cond.name]
        for c in range(2):
            if not kept[cond.name][c]:
                assert not (rgb[c] == 200).any(), cond.name  # the dropped view carries nothing


def test_libero_suites_run_disdps_protocol_by_default():
    """25 rollouts x 3 seeds (DisDP Sec. 4.2) unless --episodes says otherwise; the other
    suites keep 100; a run must cover the suite's ten tasks."""
    for name in (*SUITE_NAMES, "libero-mask"):
        assert suites.default_episodes(name) == 25
    assert suites.default_episodes("colosseum-mask") == 100
    cfg = robustness.RobustnessConfig(run_dirs=("r",), suite="libero-goal")
    assert cfg.episodes == 0 and cfg.resolved().episodes == 25 and cfg.seeds == 3
    cfg.validate()
    assert dataclasses.replace(cfg, episodes=7).resolved().episodes == 7
    goal = suites.suite_tasks("libero-goal")
    robustness.check_suite_tasks("libero-goal", tuple(reversed(goal)))
    robustness.check_suite_tasks("libero-mask", ("libero-goal-03",))
    with pytest.raises(ValueError, match="mean over its ten tasks.*--suite libero-mask"):
        robustness.check_suite_tasks("libero-goal", goal[:9])
    with pytest.raises(ValueError, match="mean over its ten tasks"):
        robustness.check_suite_tasks("libero-spatial", goal)


# -- the stand-ins' rename -------------------------------------------------------------------


def test_stand_ins_are_renamed_and_their_old_names_refused():
    assert len(registry.RENAMED) == 12 == len(boxplace.TASKS)
    for old, new in registry.RENAMED.items():
        assert old.startswith("libero_") and new == "boxplace_" + old.removeprefix("libero_")
        assert new in registry.TASKS and old not in registry.TASKS
    # Nothing registered reads as LIBERO's but LIBERO's own 30.
    assert sorted(n for n in registry.names() if "libero" in n) == sorted(LIBERO_NAMES)
    with pytest.raises(ValueError, match="'libero_object_milk' is now 'boxplace_object_milk'"):
        registry.make("libero_object_milk", render=False)
    with pytest.raises(ValueError, match="is now 'boxplace_goal_cheese_plate'"):
        registry.spec("libero_goal_cheese_plate")
    with pytest.raises(ValueError, match="unknown env 'libero_nope'"):
        registry.spec("libero_nope")
    old_run = dataclasses.replace(
        PRESETS["boxplace-goal-bc"](),
        data=dataclasses.replace(
            PRESETS["boxplace-goal-bc"]().data, tasks=tuple(registry.RENAMED)[8:]
        ),
    )
    with pytest.raises(ValueError, match="retired task name.*is now 'boxplace_goal_"):
        old_run.validate()
    assert {p.split("-")[0] for p in PRESETS if "object" in p} == {"libero", "boxplace"}


# -- presets ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["beso", "disdp"])
@pytest.mark.parametrize("suite", ["object", "spatial", "goal"])
def test_libero_presets_follow_disdps_recipe(suite, method):
    cfg: ExperimentConfig = PRESETS[f"libero-{suite}-{method}"]().validate()
    assert cfg.data.tasks == suites.suite_tasks(f"libero-{suite}")
    # The sizes the envs fix are left to ``resolve``: ten tasks, LIBERO's two cameras.
    assert cfg.policy.num_tasks is None and cfg.policy.num_cams is None
    sizes = configs.env_sizes(cfg, imitation.make_env(cfg, cfg.data.tasks[0]))
    assert sizes == {"num_tasks": 10, "num_cams": 2, "proprio_dim": 0, "action_dim": 7}
    assert cfg.policy.image_size == 128 and cfg.obs_mode == "image"
    # LIBERO's 50 demos per task collected, 60 % of them (30) trained on.
    assert cfg.data.collect_demos == 50 and cfg.data.num_demos == 30
    assert imitation.collect_config(cfg, cfg.data.tasks[3]).episodes == 50
    # 50 epochs of 10 tasks x 30 demos x (260 - H + To + Ta - 1) windows, batch 640.
    p = cfg.policy
    windows = 260 - p.pred_horizon + p.obs_horizon + p.action_horizon - 1
    assert windows == 253 and cfg.train.batch_size == 640
    assert cfg.train.steps == p.optim.total_steps == 50 * math.ceil(10 * 30 * windows / 640) == 5950
    assert cfg.eval.episodes == 75  # 25 rollouts x 3 seeds per task
    assert registry.make(cfg.data.tasks[0], render=False).config.episode_steps == 260
    assert (p.representation.kind == "disentangled") == (method == "disdp")


def test_collect_demos_below_num_demos_is_refused():
    cfg = PRESETS["libero-goal-beso"]()
    bad = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, collect_demos=20))
    with pytest.raises(ValueError, match="--data.collect-demos 20 is below --data.num-demos 30"):
        bad.validate()
    # 0 collects exactly the demos trained on (the older presets).
    plain = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, collect_demos=0))
    assert imitation.collect_config(plain.validate(), cfg.data.tasks[0]).episodes == 30


# -- the experts' success, measured in batch --------------------------------------------------


def test_the_command_line_picks_tasks_by_suite_index_or_name():
    everything = le.chosen_tasks("all", "")
    # Every task once, suite by suite, each suite's in LIBERO's order.
    assert sorted(everything) == sorted(LIBERO_NAMES)
    for first in (0, 10, 20):
        part = everything[first : first + 10]
        assert part == [f"{part[0][:-3]}-{i:02d}" for i in range(10)]
    assert le.chosen_tasks("libero_goal,libero_object", "3,7") == [
        "libero-goal-03", "libero-goal-07", "libero-object-03", "libero-object-07",
    ]  # fmt: skip
    assert le.chosen_tasks("libero_object", "libero-goal-07,libero-spatial-00") == [
        "libero-goal-07", "libero-spatial-00",
    ]  # fmt: skip
    with pytest.raises(ValueError, match="--suite \\['libero_long'\\]"):
        le.chosen_tasks("libero_long", "")
    with pytest.raises(ValueError, match="--tasks 'libero_object_milk'"):
        le.chosen_tasks("libero_object", "libero_object_milk")
    with pytest.raises(ValueError, match="not LIBERO tasks: \\['boxplace_object_milk'\\]"):
        le.measure_experts(["boxplace_object_milk"], 2)


def test_experts_markdown_has_a_row_per_task():
    rows = [
        {"task": "libero-goal-07", "instruction": "turn on the stove", "kind": "turn-on",
         "success_rate": 0.995, "successes": 995, "episodes": 1000,
         "mean_steps_to_success": 73.6},
        {"task": "libero-goal-00", "instruction": "open the middle drawer of the cabinet",
         "kind": "open", "success_rate": 0.0, "successes": 0, "episodes": 4,
         "mean_steps_to_success": float("nan")},
    ]  # fmt: skip
    lines = le.experts_markdown(rows).splitlines()
    assert len(lines) == 4 and lines[0].startswith("| task | instruction | kind | success |")
    assert (
        lines[2] == "| `libero-goal-07` | turn on the stove | turn-on | 0.995 | 995 / 1,000 | 74 |"
    )
    assert lines[3].endswith("| open | 0.000 | 0 / 4 | nan |")


@pytest.mark.slow
def test_expert_rate_command_writes_json_and_markdown(tmp_path):
    """``python -m envs.tabletop.libero_env`` at N = 3 on "turn on the stove" (about 75
    steps an episode; 50 of 50 episodes in docs/libero.md): the JSON, the JSON lines and
    the markdown table say the same, the expert solves the episodes, and a second call
    with the same ``--out`` reuses the row."""
    out = {k: tmp_path / f"experts.{k}" for k in ("json", "jsonl", "md")}
    le.main([
        "--tasks", "libero-goal-07", "--episodes", "3", "--batch", "3", "--workers", "1",
        "--json", str(out["json"]), "--markdown", str(out["md"]), "--out", str(out["jsonl"]),
    ])  # fmt: skip
    import json

    summary = json.loads(out["json"].read_text())
    (row,) = summary["tasks"]
    assert summary["episodes"] == 3 and summary["backend"] == jax.default_backend()
    assert (row["task"], row["suite"], row["index"]) == ("libero-goal-07", "libero_goal", 7)
    assert (row["instruction"], row["kind"]) == ("turn on the stove", "turn-on")
    assert row["episodes"] == 3 and row["placement_ok"] == 3
    assert row["successes"] >= 2 and row["success_rate"] == row["successes"] / 3
    assert 0 < row["mean_steps_to_success"] < 260
    assert json.loads(out["jsonl"].read_text()) == row
    assert out["md"].read_text() == le.experts_markdown([row])
    # Run again with the same --out: the task is reused, not measured (nor appended) again.
    out["md"].unlink()
    le.main([
        "--tasks", "libero-goal-07", "--episodes", "3", "--json", str(out["json"]),
        "--markdown", str(out["md"]), "--out", str(out["jsonl"]),
    ])  # fmt: skip
    assert json.loads(out["json"].read_text())["tasks"] == [row]
    assert len(out["jsonl"].read_text().splitlines()) == 1
    assert out["md"].read_text() == le.experts_markdown([row])


# -- pictures ----------------------------------------------------------------------------------


def test_contact_sheet_suite_flag_is_checked():
    from eval import contact_sheet as cs

    with pytest.raises(ValueError, match="--suite 'libero-10': not a LIBERO suite"):
        cs.ContactSheetConfig(suite="libero-10").validate()
    with pytest.raises(ValueError, match="give --suite or --env, not both"):
        cs.ContactSheetConfig(suite="libero-goal", env=("libero-goal-00",)).validate()
    cs.ContactSheetConfig(suite="libero-goal").validate()
    cs.ContactSheetConfig(env=("libero-goal-00",)).validate()  # a LIBERO config is tabletop's


def test_contact_sheet_of_a_suite_has_a_row_per_task_and_both_cameras(tmp_path, monkeypatch):
    """The sheet of a one-task 'suite' at 8 px: one row, the agent view and eye-in-hand
    columns, each showing the scene (not a blank tile)."""
    from PIL import Image

    from eval import contact_sheet as cs

    monkeypatch.setitem(suites.LIBERO_SUITE_TASKS, "libero-goal", ("libero-goal-07",))
    rows, task_row = [], cs.task_row
    monkeypatch.setattr(
        cs, "task_row", lambda env, seed: rows.append(task_row(env, seed)) or rows[-1]
    )
    path = cs.contact_sheet(
        cs.ContactSheetConfig(suite="libero-goal", resolution=8, out=tmp_path / "s.png"),
        progress=False,
    )
    (row,) = rows
    assert row.shape == (2, 8, 8, 3) and row.dtype == np.uint8
    assert all(row[c].std() > 5 for c in range(2))  # both cameras see a varied scene
    width, height = Image.open(path).size
    assert (width, height) == (round(2 * cs.TILE_INCHES * 100), round(cs.TILE_INCHES * 100))
