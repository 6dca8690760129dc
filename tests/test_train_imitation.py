"""The imitation launcher: resume equivalence, determinism, run-dir checks, CLI smoke run."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess

import jax
import numpy as np
import pytest

from lab import imitation
from lab.configs.imitation import PRESETS, EvalConfig, TrainConfig
from mjxrobust.agents.imitation import learner
from mjxrobust.checkpoint import Checkpointer


@pytest.fixture(scope="module")
def demos(smoke_demos):
    return smoke_demos


def _cfg(demos, run_dir, steps):
    cfg, _ = imitation.resolve(PRESETS["smoke"]())  # the sizes Push-T fixes filled in
    return dataclasses.replace(
        cfg,
        run_dir=run_dir,
        data=dataclasses.replace(cfg.data, demos=demos, num_demos=3),
        train=TrainConfig(
            steps=steps, batch_size=4, chunk=1, log_every=2, checkpoint_every=2, keep=3
        ),
        eval=EvalConfig(episodes=0),
    )


def _params(run_dir, cfg):
    template = learner.init(cfg.policy, jax.random.key(0))
    state, extra, step = Checkpointer(run_dir / "checkpoints").restore(template)
    return state, extra, step


def test_resume_equals_straight_run_and_is_deterministic(demos, tmp_path):
    straight = _cfg(demos, tmp_path / "a", 4)
    imitation.train(straight, progress=False)
    twice = _cfg(demos, tmp_path / "b", 2)
    imitation.train(twice, progress=False)  # "killed" after 2 steps
    imitation.train(dataclasses.replace(twice, train=straight.train), progress=False)  # resumed
    again = _cfg(demos, tmp_path / "c", 4)
    imitation.train(again, progress=False)

    a, extra_a, step_a = _params(tmp_path / "a", straight)
    b, _, step_b = _params(tmp_path / "b", straight)
    c, _, _ = _params(tmp_path / "c", straight)
    assert step_a == step_b == 4
    for x, y, z in zip(
        jax.tree.leaves(a.params), jax.tree.leaves(b.params), jax.tree.leaves(c.params), strict=True
    ):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)  # resume == straight
        np.testing.assert_array_equal(x, z)  # same seed, same params
    assert "action" in extra_a["normalizers"]
    rows = [
        json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["step"] for r in rows] == [2, 4] and all(np.isfinite(r["train/loss"]) for r in rows)


def test_frame_cache_gives_the_rendered_batches_and_resumes_either_way(demos, tmp_path):
    cfg = _cfg(demos, tmp_path / "r", 2)
    store = imitation.load_demos(cfg)
    env = imitation.make_env(cfg)
    mesh = imitation.sharding.make_mesh()
    rendered, _ = imitation.build_data(cfg, store, env, mesh)
    cached_cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, frame_cache=True))
    cached, _ = imitation.build_data(cached_cfg, store, env, mesh)
    for key in (jax.random.key(0), jax.random.key(5)):
        a, b = jax.jit(rendered.fn)(rendered.data, key), jax.jit(cached.fn)(cached.data, key)
        assert a["obs"]["rgb"].shape == (4, 2, 2, 16, 16, 3)  # B, To, cameras, H, W, RGB
        np.testing.assert_array_equal(a["obs"]["rgb"], b["obs"]["rgb"])
        np.testing.assert_array_equal(a["action"], b["action"])
    # Frames of different states differ: the comparison above can fail.
    assert not np.array_equal(a["obs"]["rgb"][0], a["obs"]["rgb"][1])
    # A run resumes with the cache switched on or off.
    imitation.prepare_run_dir(cfg)
    imitation.prepare_run_dir(cached_cfg)
    # The size check before rendering counts the very bytes the frames take.
    parts = [imitation.task_arrays(cached_cfg, store, env)]
    (cached_parts,) = imitation.with_frame_cache(cached_cfg, [env], parts)
    need = imitation.frame_cache_bytes(cached_cfg, parts)
    assert cached_parts["rgb"].nbytes == need
    # Several stores: each gets the frames of its own states.
    twice = imitation.with_frame_cache(
        cached_cfg, [env, env], [parts[0], dict(parts[0], qpos=parts[0]["qpos"][::-1])]
    )
    np.testing.assert_array_equal(twice[0]["rgb"], cached_parts["rgb"])
    np.testing.assert_array_equal(twice[1]["rgb"], cached_parts["rgb"][::-1])
    imitation.check_frame_cache_fits(cached_cfg, parts, None)
    imitation.check_frame_cache_fits(cached_cfg, parts, 2 * need)
    with pytest.raises(ValueError, match="needs .* GB of device memory for the frames"):
        imitation.check_frame_cache_fits(cached_cfg, parts, need)


def test_the_train_step_takes_the_demonstrations_as_an_argument(demos, tmp_path):
    """A jitted step that closed over the store would compile it in as constants: a
    multi-GB frame cache then stalls XLA's compile for many minutes and sits on the
    device twice. The step must read its arrays from its ``data`` argument."""
    cfg = _cfg(demos, tmp_path / "r", 2)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, frame_cache=True))
    mesh = imitation.sharding.make_mesh()
    sampler, _ = imitation.build_data(cfg, imitation.load_demos(cfg), imitation.make_env(cfg), mesh)
    frames = sampler.data["arrays"]["rgb"]
    state = learner.init(cfg.policy, jax.random.key(0))
    chunk = learner.make_train_chunk(cfg.policy, sampler.fn, 1)
    assert sum(np.asarray(c).nbytes for c in jax.make_jaxpr(chunk)(state, sampler.data).consts) < (
        frames.nbytes / 100
    )
    compiled = jax.jit(chunk).lower(state, sampler.data).compile()
    memory = compiled.memory_analysis()
    if memory is not None:  # where the backend reports it, the frames are an input
        assert memory.argument_size_in_bytes >= frames.nbytes
    black = dict(
        sampler.data, arrays=dict(sampler.data["arrays"], rgb=jax.numpy.zeros_like(frames))
    )
    _, seen = compiled(state, sampler.data)
    _, blind = compiled(state, black)  # the same program on other frames
    assert float(seen["train/loss"]) != float(blind["train/loss"])


def test_run_dir_with_another_experiment_is_refused(demos, tmp_path):
    cfg = _cfg(demos, tmp_path / "r", 2)
    imitation.prepare_run_dir(cfg)
    other = dataclasses.replace(cfg, seed=1)
    with pytest.raises(ValueError, match="seed"):
        imitation.prepare_run_dir(other)
    # More steps (extending a run) is allowed.
    imitation.prepare_run_dir(
        dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=9))
    )


def test_too_few_demos_is_reported(demos, tmp_path):
    cfg = _cfg(demos, tmp_path / "r", 2)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, num_demos=5))
    with pytest.raises(ValueError, match="fewer than"):
        imitation.load_demos(cfg)


def test_demos_without_states_are_refused_by_name(tmp_path):
    """A store without ``qpos`` (e.g. a LeRobot dataset made elsewhere, imported): the
    frames are rendered from the stored states, so training says what is missing."""
    from mjxrobust.data import load_store, save_store

    steps = {"action": np.zeros((2, 8, 2), np.float32),
             "obs": {"proprio": np.zeros((2, 8, 2), np.float32)}}  # fmt: skip
    path = save_store(tmp_path / "s", "pusht", steps, {"index": np.arange(2)},
                      config={"env_config": {"mechanics": "gym-pusht"}})  # fmt: skip
    cfg = PRESETS["smoke"]()
    env = imitation.make_env(cfg)
    with pytest.raises(ValueError, match="has no steps/qpos"):
        imitation.task_arrays(cfg, load_store(path), env)


@pytest.mark.slow
def test_smoke_preset_end_to_end_and_resume(trained_run, smoke_command):
    """The ``smoke`` CLI run of the session (collect, train, evaluate, report); the same
    command again resumes and, the run being finished, repeats no evaluation."""
    tmp, run_dir = trained_run
    result = json.loads((run_dir / "eval.json").read_text())
    assert result["episodes"] == 4 and 0.0 <= result["success_rate"] <= 1.0
    assert result["train_steps"] == 40 and result["eval_config"]["episodes"] == 4
    assert "success" in (run_dir / "report.md").read_text()
    assert result["coverage"] == "exact-polygon-v1" and 0.0 <= result["success_cov95"] <= 1.0
    assert result["max_coverage"] >= result["final_coverage"]
    assert "| success (2 cm / 10 deg, end of episode) |" in (run_dir / "report.md").read_text()
    written = (run_dir / "eval.json").stat().st_mtime_ns
    argv, env = smoke_command(tmp)
    again = subprocess.run(argv, capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (
        "is finished" in again.stdout and "holds step 40 with these --eval settings" in again.stdout
    )
    assert (run_dir / "eval.json").stat().st_mtime_ns == written
    assert json.loads(again.stdout[again.stdout.index("{") :]) == result
    bad = subprocess.run(argv + ["--train.batchsize", "3"], capture_output=True, text=True, env=env)
    assert bad.returncode != 0


@pytest.mark.slow
def test_a_finished_run_loads_no_demos_and_builds_no_model(trained_run, monkeypatch, tmp_path):
    """``train`` on the finished smoke run, moved to another directory (a copy), with
    ``trained_run``'s config and in process, returns its ``eval.json`` before touching
    the demonstrations or the policy."""
    tmp, finished = trained_run
    run_dir = shutil.copytree(finished, tmp_path / "smoke")
    cfg = PRESETS["smoke"]()
    data = dataclasses.replace(cfg.data, demos=tmp / "demos", collect_steps=24)
    cfg = dataclasses.replace(cfg, run_dir=run_dir, data=data)

    def forbidden(*args, **kwargs):
        raise AssertionError("a finished run must not get this far")

    monkeypatch.setattr(imitation, "load_demos", forbidden)
    monkeypatch.setattr(imitation.learner, "init", forbidden)
    saved = json.loads((run_dir / "eval.json").read_text())
    assert imitation.train(cfg, progress=False) == saved
    # Training asked to go on (past the schedule's end, which it must say): the run is not
    # finished, so it gets as far as its data.
    train = dataclasses.replace(cfg.train, steps=80, override_schedule=True)
    longer = dataclasses.replace(cfg, train=train)
    with pytest.raises(AssertionError, match="must not get this far"):
        imitation.train(longer, progress=False)


def test_finished_evaluation_needs_the_same_step_and_eval_settings(tmp_path):
    cfg = PRESETS["smoke"]()
    assert imitation.finished_evaluation(tmp_path, cfg, 40) is None  # no eval.json
    settings = json.loads(json.dumps(dataclasses.asdict(cfg.eval)))
    saved = {"train_steps": 40, "eval_config": settings, "success_rate": 0.5}
    (tmp_path / "eval.json").write_text(json.dumps(saved))
    assert imitation.finished_evaluation(tmp_path, cfg, 40) == saved
    assert imitation.finished_evaluation(tmp_path, cfg, 20) is None  # training went on
    more = dataclasses.replace(cfg, eval=dataclasses.replace(cfg.eval, episodes=8))
    assert imitation.finished_evaluation(tmp_path, more, 40) is None
    # Coverage figures of the old grid (no "coverage" field) are evaluated again.
    (tmp_path / "eval.json").write_text(json.dumps(dict(saved, final_coverage=0.5)))
    assert imitation.finished_evaluation(tmp_path, cfg, 40) is None
    exact = dict(saved, final_coverage=0.5, coverage="exact-polygon-v1")
    (tmp_path / "eval.json").write_text(json.dumps(exact))
    assert imitation.finished_evaluation(tmp_path, cfg, 40) == exact


def test_method_presets_differ_from_their_kind_only_where_the_papers_say():
    """DisDP's five methods and DINOv2-DP's two encoders on Push-T, per observation mode."""
    expected = {
        "disbc": ("bc", {"representation.kind": "disentangled"}),
        "disdp": ("beso", {"representation.kind": "disentangled"}),
        "beso-dropout": ("beso", {"representation.camera_dropout": 0.1}),
        "dp-resnet": ("dp-unet", {}),
        "dp-dinov2": (
            "dp-unet",
            {"encoder.kind": "dinov2", "encoder.pool": "projection", "encoder.feature_dim": 256},
        ),
    }

    def leaves(policy):  # "section.field" -> value
        out = {}
        for k, v in dataclasses.asdict(policy).items():
            out.update({f"{k}.{f}": x for f, x in v.items()} if isinstance(v, dict) else {k: v})
        return out

    for method, (base, fields) in expected.items():
        for mode in ("image", "hybrid"):
            cfg, ref = PRESETS[f"pusht-{method}-{mode}"](), PRESETS[f"pusht-{base}-{mode}"]()
            assert cfg.name == f"pusht-{method}-{mode}" and cfg.obs_mode == mode
            got, want = leaves(cfg.policy), leaves(ref.policy)
            diff = {k: v for k, v in got.items() if v != want[k]}
            assert diff == fields, method
        assert f"pusht-{method}-state" not in PRESETS  # these need cameras
    for make in PRESETS.values():
        make().policy.validate()


@pytest.mark.slow
def test_seeds_side_by_side_end_where_each_ends_alone(demos, tmp_path):
    """``seeds=(0, 5)`` trains both learners in one vmapped chunk on the same demos, each
    in its own run directory; stopped at step 2 and resumed to 4, seed 5 ends where
    seed 5 trained alone ends, and the two seeds end apart."""
    group = dataclasses.replace(_cfg(demos, tmp_path / "g", 2), seeds=(0, 5))
    imitation.train(group, progress=False)
    summary = imitation.train(dataclasses.replace(group, train=_cfg(demos, None, 4).train),
                              progress=False)  # fmt: skip
    assert summary["seeds"] == [0, 5] and summary["over_seeds"]["step"]["mean"] == 4
    alone = dataclasses.replace(_cfg(demos, tmp_path / "alone5", 4), seed=5)
    imitation.train(alone, progress=False)
    s5, _, step = _params(tmp_path / "g-seed5", alone)
    s0, _, _ = _params(tmp_path / "g-seed0", alone)
    ref, _, _ = _params(tmp_path / "alone5", alone)
    assert step == 4
    saved = json.loads((tmp_path / "g-seed5" / "config.json").read_text())
    assert saved["seed"] == 5 and saved["seeds"] == []
    # Equal up to what Adam makes of rounding: the vmapped convolutions round
    # differently, and where a gradient is ~0 its sign (so Adam's step of about lr) can
    # flip; the other seed, initialised elsewhere, differs by orders of magnitude more.
    lr, far = alone.policy.optim.lr, 0.0
    for x, y, z in zip(jax.tree.leaves(s5.params), jax.tree.leaves(ref.params),
                       jax.tree.leaves(s0.params), strict=True):  # fmt: skip
        np.testing.assert_allclose(x, y, rtol=1e-3, atol=2 * 4 * lr)
        far = max(far, float(np.max(np.abs(np.asarray(z) - np.asarray(y)))))
    assert far > 100 * lr

    def losses(run):
        text = (tmp_path / run / "metrics.jsonl").read_text()
        return [(r["step"], r["train/loss"]) for r in map(json.loads, text.splitlines())]

    (a2, l_a2), (a4, l_a4) = losses("g-seed5")
    (b2, l_b2), (b4, l_b4) = losses("alone5")
    assert (a2, a4) == (b2, b4) == (2, 4)
    np.testing.assert_allclose([l_a2, l_a4], [l_b2, l_b4], rtol=1e-3)
    with pytest.raises(ValueError, match="--seeds repeats a seed"):
        dataclasses.replace(group, seeds=(1, 1)).validate()
