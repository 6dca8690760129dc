"""Multi-task imitation (DisDP Sec. 4): task embedding, balanced batches, joint normalisers,
and the smoke-multitask preset end to end with a per-task robustness evaluation."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lab import imitation
from lab.configs.imitation import DISDP_TASKS, PRESETS, colosseum_tasks
from mjxrobust.agents import imitation as im
from mjxrobust.agents.imitation.networks import PolicyNet, dummy_inputs
from mjxrobust.data import normalize as norm_lib
from mjxrobust.data import sequence as seq_lib
from mjxrobust.data.batches import (
    make_multitask_sample_batch_fn,
    make_sample_batch_fn,
    per_task_batch_size,
)

TASKS = ("slide_block_to_target", "close_laptop_lid")

# -- task embedding ------------------------------------------------------------------------


def _obs(config, tasks):
    obs, _, _ = dummy_inputs(config, len(tasks))
    rgb = jax.random.randint(jax.random.key(1), obs["rgb"].shape, 0, 256)
    return dict(obs, rgb=rgb.astype(jnp.uint8), task=jnp.asarray(tasks, jnp.int32))


@pytest.mark.parametrize("kind", ["bc", "dp_unet"])
def test_task_embedding_changes_the_output_and_no_camera_mask_reaches_it(kind):
    config = im.tiny_config(kind, num_tasks=3, proprio_dim=0, dropout=0.0)
    params = im.init(config, jax.random.key(0)).params
    model = PolicyNet(config)
    same_images = _obs(config, [0, 0, 2])
    same_images["rgb"] = jnp.repeat(same_images["rgb"][:1], 3, axis=0)
    # Same images (and noisy chunk), different task ids: different outputs; same task: same.
    _, noisy, level = dummy_inputs(config, 3)
    if kind == "dp_unet":
        # One noisy chunk for every row, so only the task id differs between rows 0 and 2.
        noisy = jnp.repeat(jax.random.normal(jax.random.key(2), noisy.shape[1:])[None], 3, 0)
        level = level + 5
    out = jax.jit(lambda p, o: model.apply({"params": p}, o, noisy, level, False))(
        params, same_images
    )
    assert float(jnp.abs(out[0] - out[2]).max()) > 1e-4
    np.testing.assert_allclose(out[0], out[1], atol=1e-6)
    obs = _obs(config, [0, 1, 2])
    drop = jnp.asarray([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])[:, None, :].repeat(2, axis=1)
    plain = model.apply({"params": params}, obs, method=PolicyNet.encode)
    masked = model.apply({"params": params}, obs, drop, method=PolicyNet.encode)
    rows = params["task_embed"]["embedding"][jnp.asarray([0, 1, 2])]
    # The task part of the condition is the task's embedding row, masked cameras or not.
    task_plain, task_masked = (
        (plain[:, 0], masked[:, 0]) if kind == "bc" else (plain[:, -16:], masked[:, -16:])
    )
    np.testing.assert_array_equal(task_plain, rows)
    np.testing.assert_array_equal(task_masked, rows)
    assert float(jnp.abs(plain - masked).max()) > 1e-4  # the mask did reach the cameras
    with pytest.raises(ValueError, match="task"):
        im.check_obs(config, {k: v for k, v in obs.items() if k != "task"})


def test_single_task_policies_have_no_task_embedding():
    config = im.tiny_config("beso", proprio_dim=0)
    params = im.init(config, jax.random.key(0)).params
    assert "task_embed" not in params and config.num_obs_tokens == 4
    assert im.tiny_config("beso", proprio_dim=0, num_tasks=2).num_obs_tokens == 5
    with pytest.raises(ValueError, match="num_tasks"):
        im.tiny_config("beso", num_tasks=-1)


# -- data ----------------------------------------------------------------------------------


def _task_arrays(task, num_episodes, steps, nq):
    """qpos[e, t] = (nq, e, t, 0...), action[e, t] = (100 task + 10 e + t, 0...)."""
    e, t = np.meshgrid(np.arange(num_episodes), np.arange(steps), indexing="ij")
    qpos = np.zeros((num_episodes, steps, nq), np.float32)
    qpos[..., 0], qpos[..., 1], qpos[..., 2] = nq, e, t
    action = np.zeros((num_episodes, steps, 7), np.float32)
    action[..., 0] = 100 * task + 10 * e + t
    action[..., 1] = 1.0 + task  # a second dimension whose range differs per task
    return {"qpos": jnp.asarray(qpos), "action": jnp.asarray(action)}


def _render(qpos):  # "frames" that name the store (nq) and the state (episode, step)
    return jnp.broadcast_to(qpos[:3].astype(jnp.uint8), (1, 2, 2, 3))


def test_balanced_batches_take_each_tasks_rows_from_its_own_store():
    spec = seq_lib.SequenceSpec(2, 4, 2)
    parts = [_task_arrays(0, 2, 9, 11), _task_arrays(1, 3, 7, 16)]  # other qpos sizes
    norms = imitation.fit_normalizers(parts)
    per_task = per_task_batch_size(6, 2)
    fns = [
        make_sample_batch_fn(
            a,
            jnp.asarray(seq_lib.make_index(*a["qpos"].shape[:2], spec)),
            spec,
            norms,
            per_task,
            {},
            render_fn=_render,
        )  # fmt: skip
        for a in parts
    ]
    sampler = make_multitask_sample_batch_fn(fns)
    batch = jax.jit(sampler.fn)(sampler.data, jax.random.key(3))
    assert batch["obs"]["rgb"].shape == (6, 2, 1, 2, 2, 3) and batch["action"].shape == (6, 4, 7)
    np.testing.assert_array_equal(batch["obs"]["task"], [0, 0, 0, 1, 1, 1])
    action = np.asarray(norm_lib.unnormalize(norms["action"], batch["action"]))
    rgb = np.asarray(batch["obs"]["rgb"])[:, :, 0, 0, 0]  # [B, To, 3]: nq, episode, step
    for row in range(6):
        task = row // 3
        nq, steps = (11, 9) if task == 0 else (16, 7)
        assert np.all(rgb[row, :, 0] == nq)  # rendered from this task's own states
        code = np.round(action[row, :, 0]).astype(int)
        assert np.all(code // 100 == task)  # actions of this task's store
        episode, step = rgb[row, -1, 1], rgb[row, -1, 2]
        # The executed action a[To-1] belongs to the newest observed state.
        assert code[1] == 100 * task + 10 * episode + step and step < steps
    np.testing.assert_allclose(action[:3, :, 1], 1.0, atol=1e-5)
    np.testing.assert_allclose(action[3:, :, 1], 2.0, atol=1e-5)
    with pytest.raises(ValueError, match="multiple of the 2 tasks"):
        per_task_batch_size(5, 2)


def test_joint_normalizers_equal_a_numpy_fit_over_all_tasks():
    rng = np.random.default_rng(0)
    parts = [
        {"action": rng.normal(size=(2, 5, 7)), "obs": {"proprio": rng.normal(size=(2, 5, 8))}},
        {"action": 3 + rng.normal(size=(3, 4, 7)), "obs": {"proprio": rng.normal(size=(3, 4, 8))}},
    ]
    norms = imitation.fit_normalizers(parts)
    for name, get in (
        ("action", lambda p: p["action"]),
        ("proprio", lambda p: p["obs"]["proprio"]),
    ):
        flat = np.concatenate([get(p).reshape(-1, get(p).shape[-1]) for p in parts])
        np.testing.assert_allclose(norms[name].low, flat.min(0), rtol=1e-6)
        np.testing.assert_allclose(norms[name].high, flat.max(0), rtol=1e-6)
    with pytest.raises(ValueError, match="feature shapes"):
        norm_lib.fit_joint_normalizer([np.zeros((2, 3, 7)), np.zeros((2, 3, 6))], batch_ndim=2)


# -- configs ---------------------------------------------------------------------------------


def test_colosseum_presets_cover_the_registered_disdp_tasks():
    tasks = colosseum_tasks()
    assert set(TASKS) <= set(tasks) and "pusht" not in tasks
    # All ten of DisDP's tasks, in its order, now that every expert works.
    assert tasks == DISDP_TASKS and len(tasks) == 10
    for method in ("bc", "disbc", "beso", "beso-dropout", "disdp"):
        cfg = PRESETS[f"colosseum-{method}"]().validate()
        assert cfg.data.tasks == tasks and cfg.data.num_demos == 100
        assert cfg.policy.num_tasks is None and cfg.policy.num_cams is None  # from the envs
        assert cfg.train.batch_size % len(tasks) == 0
    bad = PRESETS["smoke-multitask"]()
    with pytest.raises(ValueError, match="num-tasks"):
        dataclasses.replace(bad, policy=dataclasses.replace(bad.policy, num_tasks=3)).validate()


def test_runs_written_before_the_multitask_fields_still_resume(tmp_path):
    cfg = dataclasses.replace(PRESETS["smoke"](), run_dir=tmp_path / "old")
    imitation.prepare_run_dir(cfg)
    path = tmp_path / "old" / "config.json"
    old = json.loads(path.read_text())
    del old["data"]["tasks"], old["data"]["collect_steps"], old["policy"]["num_tasks"]
    path.write_text(json.dumps(old))
    imitation.prepare_run_dir(cfg)  # no "different experiment" error
    with pytest.raises(ValueError, match="data"):
        other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, tasks=TASKS))
        imitation.prepare_run_dir(other)


# -- end to end ------------------------------------------------------------------------------


def _run(args, tmp):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp / "cache"))
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, env=env)


def _write_store(path, task, num_episodes=1, steps=24):
    """A tiny demo store of ``task`` written directly (no expert rollout, which would cost a
    compile per task): the qpos of reset states (the arm at rest, a sampled layout; what
    ``env.reset`` starts from, without its kinematics pass), arm joints jittered per step,
    random actions in [-1, 1]. The pipeline under test only needs valid states and
    actions."""
    from envs import registry
    from mjxrobust.data import save_store

    env = registry.make(task, render=False)
    keys = jax.random.split(jax.random.key(7), num_episodes)
    layouts = jax.vmap(env.task.sample_layout)(keys)
    task_q = np.asarray(jax.vmap(env.task.layout_qpos)(layouts))
    rest = np.broadcast_to(env.rest_qpos, (num_episodes, env.rest_qpos.size))
    qpos = np.concatenate([rest, task_q], axis=1)
    rng = np.random.default_rng(0)
    qpos = np.repeat(qpos[:, None], steps, axis=1)
    qpos[..., :7] += rng.normal(0.0, 0.02, qpos[..., :7].shape)
    action = rng.uniform(-1.0, 1.0, (num_episodes, steps, env.action_size))
    save_store(
        path,
        task,
        steps={"qpos": qpos.astype(np.float32), "action": action.astype(np.float32)},
        episodes={"index": np.arange(num_episodes, dtype=np.int64)},
        config={"env_config": dataclasses.asdict(env.config)},
    )


@pytest.fixture(scope="module")
def multitask_run(tmp_path_factory):
    """The smoke-multitask preset on hand-written 1-demo stores, 4 steps. The final
    evaluation is off (``--eval.episodes 0``): each task's rollout compile costs minutes on
    a 2-core CPU, and the robustness test below runs a per-task rollout of this run;
    the per-task summary and report are checked on hand-made results."""
    tmp = tmp_path_factory.mktemp("multitask")
    for task in TASKS:
        _write_store(tmp / "demos" / task, task)
    args = ["train.imitation", "smoke-multitask", "--run-dir", str(tmp / "run"),
            "--data.demos", str(tmp / "demos"), "--eval.episodes", "0"]  # fmt: skip
    proc = _run(args, tmp)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp, args


@pytest.mark.slow
def test_smoke_multitask_trains_on_separate_stores_and_resumes(multitask_run):
    from mjxrobust.data import load_store

    tmp, args = multitask_run
    run = tmp / "run"
    sizes = {t: load_store(tmp / "demos" / t, t).steps["qpos"].shape for t in TASKS}
    assert sizes[TASKS[0]][-1] != sizes[TASKS[1]][-1]  # separate stores, other qpos sizes
    config = json.loads((run / "config.json").read_text())
    assert config["data"]["tasks"] == list(TASKS) and config["policy"]["num_tasks"] == 2
    rows = (run / "metrics.jsonl").read_text().splitlines()
    assert json.loads(rows[-1])["step"] == 4
    again = _run(args, tmp)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "resuming" in again.stdout and "from step 4" in again.stdout
    assert (run / "metrics.jsonl").read_text().splitlines() == rows  # no retraining
    bad = _run(args[:2] + ["--run-dir", str(tmp / "bad"), "--train.batch-size", "3",
                           "--data.demos", str(tmp / "demos")], tmp)  # fmt: skip
    assert bad.returncode != 0 and "multiple of the 2 tasks" in bad.stderr


def _task_result(success, mu1):
    stl = {"mu1": mu1, "mu2t": 0.5, "mu2r": 0.0, "mu3": 0.25}
    return {"success_rate": success, "success_ever_rate": success, "stl": stl}


def test_per_task_summary_is_the_unweighted_mean_and_the_report_has_a_column_per_task(tmp_path):
    per_task = {TASKS[0]: _task_result(0.2, 0.1), TASKS[1]: _task_result(0.6, 0.4)}
    mean = imitation.mean_over_tasks(per_task)
    assert mean["success_rate"] == pytest.approx(0.4) and mean["stl"]["mu1"] == pytest.approx(0.25)
    assert "final_coverage" not in mean  # only when every task reports one
    cfg = PRESETS["smoke-multitask"]()
    result = {"tasks": per_task, "mean": mean, "episodes": 2, "steps_per_episode": 24,
              "episodes_per_second": 1.0, "device": "cpu", "train_steps": 4}  # fmt: skip
    imitation.write_report(tmp_path, cfg, result)
    report = (tmp_path / "report.md").read_text().splitlines()
    header = report.index(f"| metric | {TASKS[0]} | {TASKS[1]} | mean |")
    assert report[header + 2] == "| success | 0.200 | 0.600 | 0.400 |"
    assert json.loads((tmp_path / "eval.json").read_text())["mean"]["success_rate"] == 0.4


def _cell(success):
    return {"per_seed": [{"seed": 0, "success": success, "episodes": 2}],
            "mean": {"success": success}, "std": {"success": 0.0}}  # fmt: skip


def test_multitask_report_puts_the_runs_side_by_side_on_their_task_averages(tmp_path):
    """Hand-computed: run a scores 0.2 and 0.6 on the two tasks (average 0.4), run b 0.5
    on both (0.5, the best, in bold), as DisDP Tables 2-3 lay methods out."""
    from eval import report

    scores = {"a": (0.2, 0.6), "b": (0.5, 0.5)}
    per_task = {}
    for i, task in enumerate(TASKS):
        runs = [{"name": n, "run_dir": f"runs/{n}", "experiment": "x", "policy": "beso",
                 "obs_mode": "image", "checkpoint_step": 4,
                 "results": {"nominal": _cell(v[i])}} for n, v in scores.items()]  # fmt: skip
        per_task[task] = {
            "suite": "colosseum-mask", "description": "camera dropout", "episodes_per_seed": 2,
            "seeds": [0], "split": "eval", "steps": 24, "runs": runs,
            "conditions": [{"name": "nominal", "label": "Nominal", "axis": None}],
        }  # fmt: skip
    result = report.multitask_results(per_task)
    paths = report.write_multitask(tmp_path, result, plots=True)
    table = paths["table"].read_text().splitlines()
    start = table.index("## The runs side by side, averaged over the 2 tasks")
    assert table[start + 2 : start + 7] == [
        "### Success rate", "", "| Condition | a | b |", "| --- | --- | --- |",
        "| Nominal | 0.400 ± 0.000 | **0.500 ± 0.000** |",
    ]  # fmt: skip
    assert "| Nominal | 0.200 ± 0.000 | 0.600 ± 0.000 | 0.400 ± 0.000 |" in table
    assert paths["success"].stat().st_size > 0


@pytest.mark.slow
def test_robustness_of_a_multitask_run_writes_per_task_and_mean_tables(multitask_run):
    tmp, _ = multitask_run
    run = tmp / "run"
    conditions = ["nominal", "mask:left_shoulder"]
    args = ["eval.robustness", str(run), "--suite", "colosseum-mask", "--episodes", "2",
            "--seeds", "1", "--steps", "24", "--no-plots", "--conditions", *conditions]  # fmt: skip
    out = run / "robustness" / "colosseum-mask"
    # One share of the tasks first, as a process of a split evaluation would run it.
    first = _run([*args, "--tasks", TASKS[0]], tmp)
    assert first.returncode == 0, first.stderr[-3000:]
    assert (out / TASKS[0] / "results.json").exists() and not (out / TASKS[1]).exists()
    assert not (out / "results.json").exists() and f"wait for ['{TASKS[1]}']" in first.stdout
    done = (out / TASKS[0] / "results.json").stat().st_mtime_ns
    # The last call evaluates the other task only and writes the tables over both.
    proc = _run(args, tmp)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"{TASKS[0]}: reusing" in proc.stdout and f"{TASKS[1]}: reusing" not in proc.stdout
    assert (out / TASKS[0] / "results.json").stat().st_mtime_ns == done
    result = json.loads((out / "results.json").read_text())
    assert result["tasks"] == list(TASKS)
    assert [c["name"] for c in result["conditions"]] == conditions
    (r,) = result["runs"]
    for cond in conditions:
        per_task = [r["tasks"][t][cond]["mean"]["success"] for t in TASKS]
        assert r["average"][cond]["mean"]["success"] == pytest.approx(np.mean(per_task))
    for t in TASKS:
        task_result = json.loads((out / t / "results.json").read_text())
        assert task_result["task"] == t and (out / t / "table.md").stat().st_size > 0
    table = (out / "table.md").read_text().splitlines()
    start = table.index("### run: Success rate")
    assert table[start + 2] == f"| Condition | {TASKS[0]} | {TASKS[1]} | Average |"
    assert table[start + 4].startswith("| Nominal |")


@pytest.mark.slow
def test_robustness_reuses_a_task_only_under_the_same_settings(multitask_run, tmp_path):
    """``finished_result`` against a hand-edited results.json: every setting it compares
    invalidates it when changed; --tasks names are checked before anything runs."""
    from eval import robustness
    from lab import runs

    tmp, _ = multitask_run
    cfg = robustness.RobustnessConfig(
        run_dirs=(tmp / "run",), suite="colosseum-mask", episodes=2, seeds=1, steps=24,
        conditions=("nominal",), out=tmp_path,
    )  # fmt: skip
    narrowed = [runs.for_task(runs.load_run(tmp / "run"), TASKS[1])]
    env_cond = robustness.suites.make_suite("colosseum-mask", runs.make_run_env(narrowed[0]))
    conds = [c.describe() for c in env_cond.select(["nominal"]).conditions]
    r = narrowed[0]
    stored = {
        "version": robustness.report.VERSION, "suite": "colosseum-mask", "task": TASKS[1],
        "episodes_per_seed": 2, "seeds": [0], "steps": 24,
        "conditions": json.loads(json.dumps(conds)),
        "runs": [{"name": r.name, "run_dir": str(r.run_dir), "checkpoint_step": r.step}],
    }  # fmt: skip
    path = tmp_path / "results.json"
    path.write_text(json.dumps(stored))
    assert robustness.finished_result(cfg, narrowed, tmp_path) == stored
    changed = {"episodes": 3, "seeds": 2, "seed": 1, "steps": 30, "conditions": ()}
    for field, value in changed.items():
        other = dataclasses.replace(cfg, **{field: value})
        assert robustness.finished_result(other, narrowed, tmp_path) is None, field
    path.write_text(json.dumps({**stored, "runs": [{**stored["runs"][0], "checkpoint_step": 2}]}))
    assert robustness.finished_result(cfg, narrowed, tmp_path) is None
    path.write_text("{not json")
    assert robustness.finished_result(cfg, narrowed, tmp_path) is None
    with pytest.raises(ValueError, match="not among the runs' tasks"):
        robustness.robustness(dataclasses.replace(cfg, tasks=("hockey",)), progress=False)
