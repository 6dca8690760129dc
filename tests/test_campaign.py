"""``python -m train.campaign``: its commands, its ledger, and an evaluation end to end."""

from __future__ import annotations

import json
import pathlib
import shlex
import sys

import pytest
import tyro

from lab import collect, imitation
from train import campaign


def _cfg(tmp: pathlib.Path, *presets: str, **kw) -> campaign.CampaignConfig:
    return campaign.CampaignConfig(presets=presets, out=tmp / "c", **kw)


def test_cli_args_give_back_the_collect_config():
    exp = campaign.resolve("smoke-multitask", "--data.num-demos 7 --data.action-noise 0.01")
    c = imitation.collect_config(exp, exp.task_names[1])
    assert (c.env, c.episodes, c.views, c.action_noise) == (exp.task_names[1], 7, 0, 0.01)
    assert tyro.cli(collect.CollectConfig, args=campaign.cli_args(c)) == c
    flipped = collect.CollectConfig(frames=True, overwrite=True, env="pusht")
    assert campaign.cli_args(flipped) == ["--frames", "--overwrite"]
    assert tyro.cli(collect.CollectConfig, args=campaign.cli_args(flipped)) == flipped
    with pytest.raises(ValueError, match="do not parse for smoke"):
        campaign.resolve("smoke", "--data.no-such-field 3")


def test_collect_commands_cover_the_missing_stores_once(tmp_path):
    demos = tmp_path / "demos"
    args = f"--data.demos {demos} --data.num-demos 3"
    configs = {p: campaign.resolve(p, args) for p in ("smoke-multitask",)}
    tasks = configs["smoke-multitask"].task_names
    cmds = campaign.collect_commands(configs)
    assert [c.name for c in cmds] == list(tasks)
    first = cmds[0].argv
    assert first[:3] == (sys.executable, "-m", "train.collect")
    assert tyro.cli(collect.CollectConfig, args=list(first[3:])) == collect.CollectConfig(
        env=tasks[0], episodes=3, out=demos / tasks[0], views=0, steps=24
    )
    # A store already there is not collected again.
    (demos / tasks[0]).mkdir(parents=True)
    (demos / tasks[0] / "manifest.json").write_text("{}")
    assert [c.name for c in campaign.collect_commands(configs)] == list(tasks[1:])
    # Presets reading more or fewer episodes of one store share it, collected for the
    # one that reads most; a store wanted with other noise cannot be shared.
    more = campaign.resolve("smoke-multitask", f"--data.demos {demos} --data.num-demos 5")
    both = campaign.collect_commands({"a": configs["smoke-multitask"], "b": more})
    assert [c.argv[c.argv.index("--episodes") + 1] for c in both] == ["5"]
    noisy = campaign.resolve("smoke-multitask", f"{args} --data.action-noise 0.01")
    with pytest.raises(ValueError, match="otherwise than another preset"):
        campaign.collect_commands({"a": configs["smoke-multitask"], "b": noisy})


def test_eval_commands_split_multitask_by_task_and_merge_single_task_runs(tmp_path):
    multi = _cfg(tmp_path, "smoke-multitask", suites=("colosseum-mask",), episodes=4, seeds=2,
                 eval_args="--steps 10")  # fmt: skip
    configs = {"smoke-multitask": campaign.resolve("smoke-multitask", "")}
    parts, tables = campaign.eval_commands(multi, configs, "colosseum-mask")
    out = tmp_path / "c" / "robustness" / "colosseum-mask"
    run = str(tmp_path / "c" / "runs" / "smoke-multitask")
    tasks = configs["smoke-multitask"].task_names
    common = ["--suite", "colosseum-mask", "--episodes", "4", "--seeds", "2", "--steps", "10"]
    assert [list(p.argv[3:]) for p in parts] == [
        [run, *common, "--out", str(out), "--tasks", t] for t in tasks
    ]
    assert list(tables.argv[3:]) == [run, *common, "--out", str(out)]

    single = _cfg(tmp_path, "smoke", "pusht-quick", suites=("pusht-camera-mask",))
    configs = {p: campaign.resolve(p, "") for p in single.presets}
    parts, tables = campaign.eval_commands(single, configs, "pusht-camera-mask")
    out = tmp_path / "c" / "robustness" / "pusht-camera-mask"
    assert [p.argv[3] for p in parts] == [str(tmp_path / "c" / "runs" / p) for p in single.presets]
    assert [p.argv[-1] for p in parts] == [str(out / "smoke"), str(out / "pusht-quick")]
    assert list(tables.argv[3:]) == ["--merge", str(out / "smoke"), str(out / "pusht-quick"),
                                     "--out", str(out)]  # fmt: skip

    mixed = {"smoke": configs["smoke"], "smoke-multitask": campaign.resolve("smoke-multitask", "")}
    with pytest.raises(ValueError, match="different tasks"):
        campaign.eval_commands(_cfg(tmp_path, *mixed), mixed, "pusht-camera-mask")


def test_flag_strings_may_follow_their_flag_after_a_space():
    argv = ["smoke", "--train-args", "--train.steps 4 --data.frame-cache", "--suites",
            "pusht-camera-mask", "--eval-args", "--steps 9", "--jobs", "2"]  # fmt: skip
    joined = campaign.join_flag_strings(argv)
    assert joined == ["smoke", "--train-args=--train.steps 4 --data.frame-cache", "--suites",
                      "pusht-camera-mask", "--eval-args=--steps 9", "--jobs", "2"]  # fmt: skip
    cfg = tyro.cli(campaign.CampaignConfig, args=joined)
    assert (cfg.train_args, cfg.eval_args, cfg.jobs) == ("--train.steps 4 --data.frame-cache",
                                                         "--steps 9", 2)  # fmt: skip
    # The "=" form, and everything else, passes through as it was.
    same = ["smoke", "--train-args=--train.steps 4", "--out", "x"]
    assert campaign.join_flag_strings(same) == same
    assert campaign.join_flag_strings(["smoke", "--train-args"]) == ["smoke", "--train-args"]


def test_bad_flags_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        _cfg(tmp_path, "smok").validate()
    with pytest.raises(ValueError, match="needs --suites"):
        _cfg(tmp_path, "smoke").validate()
    with pytest.raises(ValueError, match="unknown suite"):
        _cfg(tmp_path, "smoke", suites=("mask",)).validate()
    with pytest.raises(ValueError, match="--run-dir"):
        _cfg(tmp_path, "smoke", stages=("train",), train_args="--run-dir=x").validate()
    with pytest.raises(ValueError, match="unknown stage"):
        _cfg(tmp_path, "smoke", stages=("fit",)).validate()
    assert not (tmp_path / "c").exists()


def test_dry_run_prints_every_stage_and_runs_nothing(tmp_path):
    cfg = _cfg(tmp_path, "smoke", "pusht-bc-hybrid", suites=("pusht-camera-mask",), dry_run=True,
               train_args=f"--data.demos {tmp_path / 'demos'}")  # fmt: skip
    said: list[str] = []
    assert campaign.campaign(cfg, said.append) == {"tables": {}, "seconds": 0.0}
    heads = [s for s in said if s.startswith("==")]
    assert heads == ["== collect: 1 process(es)", "== train: 2 process(es)",
                     "== eval + probe: 4 process(es)",
                     "== tables pusht-camera-mask: 1 process(es)"]  # fmt: skip
    train = said[said.index("== train: 2 process(es)") + 1].split()
    assert train[1:5] == ["-m", "train.imitation", "smoke", "--run-dir"]
    after = said[said.index("== eval + probe: 4 process(es)") + 1 :][:4]
    assert [a.split()[2] for a in after] == ["eval.robustness"] * 2 + ["eval.probe"] * 2
    assert after[2].split()[1:] == ["-m", "eval.probe", str(tmp_path / "c" / "runs" / "smoke"),
                                    "--out", str(tmp_path / "c" / "probe" / "smoke")]  # fmt: skip
    assert said[-1].split()[3] == "--merge"
    assert not (tmp_path / "c").exists() and not (tmp_path / "demos").exists()


def test_run_commands_logs_records_and_skips_what_succeeded(tmp_path):
    ledger = campaign.Ledger(tmp_path / "campaign.json", _cfg(tmp_path, "smoke"))
    ok = campaign.Command("eval", "ok", (sys.executable, "-c", "print('fine')"))
    bad = campaign.Command("eval", "bad", (sys.executable, "-c", "raise SystemExit(3)"))
    said: list[str] = []
    failed = campaign.run_commands([ok, bad], 2, ledger, tmp_path / "logs", said.append)
    assert failed == [bad]
    assert "fine" in (tmp_path / "logs" / "eval-ok.log").read_text()
    record = json.loads((tmp_path / "campaign.json").read_text())["commands"]
    assert sorted((c["name"], c["rc"]) for c in record) == [("bad", 3), ("ok", 0)]
    # A second campaign over the same ledger runs only what failed.
    again = campaign.Ledger(tmp_path / "campaign.json", _cfg(tmp_path, "smoke"))
    said.clear()
    assert campaign.run_commands([ok, bad], 1, again, tmp_path / "logs", said.append) == [bad]
    assert "eval ok: done in an earlier call, skipped" in said
    assert sum(c["name"] == "ok" for c in again.data["commands"]) == 1


def test_a_variant_is_a_preset_under_its_own_name_with_its_own_flags(tmp_path):
    """``NAME=PRESET FLAGS`` (an ablation) trains the preset into runs/NAME with its flags
    after --train-args (so they win), and goes into the tables under NAME."""
    demos = tmp_path / "demos"
    cfg = _cfg(tmp_path, "pusht-bc-hybrid", "quick-lr=pusht-bc-hybrid --policy.optim.lr 1e-3",
               suites=("pusht-camera-mask",), dry_run=True,
               train_args=f"--data.demos {demos} --policy.optim.lr 5e-4")  # fmt: skip
    assert [(r.name, r.preset, r.flags) for r in cfg.runs] == [
        ("pusht-bc-hybrid", "pusht-bc-hybrid", ()), ("quick-lr", "pusht-bc-hybrid", ("--policy.optim.lr", "1e-3"))]  # fmt: skip
    configs = campaign.resolve_runs(cfg)
    assert (configs["pusht-bc-hybrid"].policy.optim.lr, configs["quick-lr"].policy.optim.lr) == (
        5e-4,
        1e-3,
    )
    said: list[str] = []
    campaign.campaign(cfg, said.append)
    runs = tmp_path / "c" / "runs"
    # One store for both (same data flags), two runs.
    assert "== collect: 1 process(es)" in said
    start = said.index("== train: 2 process(es)") + 1
    train = [shlex.split(line)[1:] for line in said[start : start + 2]]
    common = ["--data.demos", str(demos), "--policy.optim.lr", "5e-4"]
    assert train == [
        ["-m", "train.imitation", "pusht-bc-hybrid", "--run-dir", str(runs / "pusht-bc-hybrid"), *common],
        ["-m", "train.imitation", "pusht-bc-hybrid", "--run-dir", str(runs / "quick-lr"), *common,
         "--policy.optim.lr", "1e-3"],
    ]  # fmt: skip
    probes = [shlex.split(line) for line in said if " eval.probe " in line]
    assert [p[3] for p in probes] == [str(runs / "pusht-bc-hybrid"), str(runs / "quick-lr")]
    out = tmp_path / "c" / "robustness" / "pusht-camera-mask"
    assert shlex.split(said[-1])[3:] == ["--merge", str(out / "pusht-bc-hybrid"), str(out / "quick-lr"),
                                         "--out", str(out)]  # fmt: skip

    def refused(*runs, match):
        with pytest.raises(ValueError, match=match):
            campaign.resolve_runs(_cfg(tmp_path, *runs, suites=("pusht-camera-mask",)))

    refused("=pusht-bc-hybrid --policy.optim.lr 1e-3", match="NAME=PRESET")
    refused("pusht-bc-hybrid --policy.optim.lr 1e-3", match="NAME=PRESET")
    refused("x=", match="names no preset")
    refused("x=pusht-quik", match="unknown preset")
    refused("pusht-quick", "pusht-quick=pusht-quick --policy.optim.lr 1e-3", match="given twice")
    refused("x=pusht-bc-hybrid --run-dir y", match="--run-dir")
    refused("x=pusht-bc-hybrid --policy.no-such 1", match="do not parse for x")
    assert not (tmp_path / "c").exists()


def test_a_failed_probe_fails_the_campaign_only_after_the_evaluation(tmp_path, monkeypatch):
    marker = tmp_path / "evaluated"

    def failing(stage, names):
        code = f"raise SystemExit('{stage} broke')"
        return [campaign.Command(stage, n, (sys.executable, "-c", code)) for n in names]

    def fake_probes(cfg, configs):
        return failing("probe", configs)

    def fake_eval(cfg, configs, suite):
        touch = f"import pathlib; pathlib.Path({str(marker)!r}).touch()"
        return ([campaign.Command("eval", "part", (sys.executable, "-c", touch))],
                campaign.Command("tables", "merge", (sys.executable, "-c", "print('merged')")))  # fmt: skip

    monkeypatch.setattr(campaign, "probe_commands", fake_probes)
    monkeypatch.setattr(campaign, "eval_commands", fake_eval)
    cfg = _cfg(tmp_path, "smoke", suites=("pusht-camera-mask",), stages=("probe", "eval"))
    said: list[str] = []
    with pytest.raises(RuntimeError, match="probe broke(.|\n)*every other stage ran"):
        campaign.campaign(cfg, said.append)
    assert marker.exists()
    assert any(s.startswith("== tables pusht-camera-mask") for s in said)
    # A failure of any other stage still stops the campaign at once.
    marker.unlink()
    monkeypatch.setattr(campaign, "probe_commands", lambda cfg, configs: [])
    monkeypatch.setattr(campaign, "train_commands", lambda cfg: failing("train", cfg.presets))
    cfg = _cfg(tmp_path, "smoke", suites=("pusht-camera-mask",), stages=("train", "eval"))
    with pytest.raises(RuntimeError, match="train broke"):
        campaign.campaign(cfg, said.append)
    assert not marker.exists()


# A child that succeeds only if the other named child runs at the same time: it leaves
# its token and waits up to 20 s for the other's.
_MEET = """
import pathlib, sys, time
d = pathlib.Path(sys.argv[1]); d.mkdir(exist_ok=True)
(d / sys.argv[2]).touch()
for _ in range(200):
    if (d / sys.argv[3]).exists():
        sys.exit(0)
    time.sleep(0.1)
sys.exit(f"{sys.argv[3]} never ran beside {sys.argv[2]}")
"""


def test_probes_and_evaluations_run_side_by_side_before_the_tables(tmp_path, monkeypatch):
    tokens = tmp_path / "tokens"

    def meet(stage, me, other):
        return campaign.Command(stage, me, (sys.executable, "-c", _MEET, str(tokens), me, other))

    def fake_eval(cfg, configs, suite):
        tables = f"import pathlib; assert len(list(pathlib.Path({str(tokens)!r}).iterdir())) == 2"
        return ([meet("eval", "part", "probe")],
                campaign.Command("eval", f"{suite}-tables", (sys.executable, "-c", tables)))  # fmt: skip

    monkeypatch.setattr(
        campaign, "probe_commands", lambda cfg, configs: [meet("probe", "probe", "part")]
    )
    monkeypatch.setattr(campaign, "eval_commands", fake_eval)
    cfg = _cfg(tmp_path, "smoke", suites=("pusht-camera-mask",), stages=("probe", "eval"), jobs=2)
    said: list[str] = []
    campaign.campaign(cfg, said.append)
    record = json.loads((tmp_path / "c" / "campaign.json").read_text())["commands"]
    assert [(c["name"], c["rc"]) for c in record][-1] == ("pusht-camera-mask-tables", 0)
    assert sorted(c["name"] for c in record if c["rc"] == 0) == [
        "part", "probe", "pusht-camera-mask-tables"]  # fmt: skip
    assert any(s.startswith("== eval + probe: 2 process(es), 2 at once") for s in said)


def test_children_share_a_compilation_cache_in_the_campaign_dir(tmp_path, monkeypatch):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    ledger = campaign.Ledger(tmp_path / "campaign.json", _cfg(tmp_path, "smoke"))
    show = "import os; print('cache=' + os.environ['JAX_COMPILATION_CACHE_DIR'])"
    cmd = campaign.Command("eval", "env", (sys.executable, "-c", show))
    env = campaign.child_env(tmp_path / "c")
    assert campaign.run_commands([cmd], 1, ledger, tmp_path / "logs", print, env) == []
    assert (
        f"cache={tmp_path / 'c' / 'xla_cache'}" in (tmp_path / "logs" / "eval-env.log").read_text()
    )
    assert "JAX_COMPILATION_CACHE_DIR" not in campaign.child_env()  # no campaign dir, no cache
    # A cache the user chose wins.
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
    assert campaign.child_env(tmp_path / "c")["JAX_COMPILATION_CACHE_DIR"] == str(tmp_path / "mine")


# A child that "runs out of device memory" when another child runs beside it: it leaves
# a token in a shared directory for 2 s, watching for the others' tokens, and fails as
# XLA does on a full card if it saw one.
_GREEDY = """
import os, pathlib, sys, time
d = pathlib.Path(sys.argv[1]); d.mkdir(exist_ok=True)
me = d / str(os.getpid()); me.touch()
crowded = False
for _ in range(20):
    crowded = crowded or len(list(d.iterdir())) > 1
    time.sleep(0.1)
me.unlink()
if crowded:
    sys.exit("jax.errors.JaxRuntimeError: RESOURCE_EXHAUSTED: Out of memory while trying "
             "to allocate 2.01GiB with allocator GPU_0_bfc")
print("alone")
"""


def test_a_stage_reruns_children_that_ran_out_of_device_memory_fewer_at_a_time(tmp_path):
    ledger = campaign.Ledger(tmp_path / "campaign.json", _cfg(tmp_path, "smoke"))
    tokens = tmp_path / "tokens"
    cmds = [campaign.Command("eval", f"t{i}", (sys.executable, "-c", _GREEDY, str(tokens)))
            for i in range(3)]  # fmt: skip
    said: list[str] = []
    campaign.run_stage("eval x", cmds, 3, ledger, tmp_path / "logs", said.append)
    record = json.loads((tmp_path / "campaign.json").read_text())["commands"]
    assert [c["rc"] for c in record if c["name"] == "t0"][-1] == 0
    assert all(any(c["name"] == f"t{i}" and c["rc"] == 0 for c in record) for i in range(3))
    assert any(c["rc"] != 0 for c in record)  # the first round did crowd the card
    assert any("ran out of device memory" in s and "1 at once" in s for s in said)
    # A failure of another kind is not retried: it stops the stage with its log.
    bad = campaign.Command("eval", "bad", (sys.executable, "-c", "raise SystemExit('boom')"))
    with pytest.raises(RuntimeError, match="boom"):
        campaign.run_stage("eval y", [bad], 2, ledger, tmp_path / "logs", said.append)
    assert sum(c["name"] == "bad" for c in ledger.data["commands"]) == 1


def test_out_of_memory_is_read_from_the_last_attempt_of_a_log(tmp_path):
    log = tmp_path / "eval-a.log"
    log.write_text("$ python -m eval.robustness\nCUDA_ERROR_OUT_OF_MEMORY: out of memory\n"
                   "$ python -m eval.robustness\nValueError: bad suite\n")  # fmt: skip
    assert not campaign.ran_out_of_memory(log)
    log.write_text("$ python -m x\nfine\n$ python -m x\nRESOURCE_EXHAUSTED: ...\n")
    assert campaign.ran_out_of_memory(log)
    assert not campaign.ran_out_of_memory(tmp_path / "missing.log")


@pytest.mark.slow
def test_eval_stage_end_to_end_matches_a_direct_evaluation(trained_run, monkeypatch):
    """The campaign's eval stage on the shared trained run (linked in as its run): one
    ``eval.robustness`` child, then ``--merge`` writes the table with its numbers."""
    tmp, run = trained_run
    out = tmp / "campaign"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "smoke").symlink_to(run)
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp / "cache"))
    cfg = campaign.CampaignConfig(
        presets=("smoke",), out=out, stages=("eval",), suites=("pusht-camera-noise",),
        episodes=2, seeds=1, eval_args="--steps 12 --conditions nominal noise:scene@0.25",
    )  # fmt: skip
    said: list[str] = []
    result = campaign.campaign(cfg, said.append)
    tables = pathlib.Path(result["tables"]["pusht-camera-noise"])
    merged = json.loads((tables / "results.json").read_text())
    part = json.loads((tables / "smoke" / "results.json").read_text())
    assert merged["runs"] == part["runs"] and [r["name"] for r in merged["runs"]] == ["smoke"]
    assert "| Condition | smoke |" in (tables / "table.md").read_text()
    assert [c["name"] for c in merged["conditions"]] == ["nominal", "noise:scene@0.25"]
    # Run again: both commands are skipped, nothing is evaluated twice.
    said.clear()
    campaign.campaign(cfg, said.append)
    assert sum("done in an earlier call, skipped" in s for s in said) == 2
