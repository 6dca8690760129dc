"""A whole comparison in one command: ``python -m train.campaign PRESET ... --suites S ...``.

Example (DisDP Tables 1-2 on the Colosseum-style suite, one GPU)::

    python -m train.campaign colosseum-beso colosseum-disdp --out runs/tables \\
        --train-args="--train.max-minutes 15 --data.frame-cache --eval.episodes 0" \\
        --suites colosseum-mask colosseum-noise --episodes 20 --seeds 2

A run given as ``NAME=PRESET FLAGS`` (one word: quote it) is a variant, for an
ablation beside its preset: ``"disbc-ld0.1=pusht-disbc-image --policy.representation.lambda-disent
0.1"`` trains ``pusht-disbc-image`` with that flag after ``--train-args`` (so it wins)
into ``OUT/runs/disbc-ld0.1``, and the tables name the run ``disbc-ld0.1``.

(``--train-args=`` and ``--eval-args=`` take their flags as one string, joined by
``=``: a separate word starting with ``--`` would read as a flag of this command.)

Three stages, each a set of child processes of the other launchers, so a stage
spreads over the cores and one accelerator (each child holds only the device
memory it uses: ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` unless set):

1. ``collect``: every demonstration store the presets need and lack, one
   ``python -m train.collect`` per store, ``--jobs`` at once. The stores are
   collected before training so that runs sharing one are not racing to write it.
2. ``train``: every run at once (``--train-jobs`` bounds it), ``python -m
   train.imitation PRESET --run-dir OUT/runs/NAME`` plus ``--train-args`` and the
   run's own flags.
3. ``probe``: ``python -m eval.probe`` on every run with cameras: held-out R^2 of
   linear read-outs of the stored state from each camera's features (and a
   disentangled run's shared and private embeddings), in ``OUT/probe/NAME``.
4. ``eval``: every suite on every run. Multi-task runs: one ``python -m
   eval.robustness`` per task (``--tasks``, all runs side by side), then the call
   that joins them into the tables over tasks. Single-task runs: one call per run,
   then ``--merge`` puts the runs side by side.

The probes and every suite's evaluation calls share one queue, ``--jobs`` at once,
since none needs another's output: their compiles overlap on the host's cores and
their episodes on the accelerator. Each suite's tables follow once all of them ended.

Everything lands in ``--out``: ``runs/``, ``probe/``, ``robustness/<suite>/`` (the tables),
``logs/`` (one log per child), ``xla_cache/`` (the children's compiled programs),
``gpu_utilization.csv`` (where ``nvidia-smi`` exists) and ``campaign.json`` (every
command, its exit status and seconds).
Re-running the same command skips the commands that already succeeded and
resumes the rest (training resumes from its latest checkpoint). Children that ran
out of device memory side by side run again, half as many at once, down to one at a
time. Any other failing child stops the campaign after its stage, with the end of its
log; a failed probe only after the evaluation, which it must not cost.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Annotated, Any

import tyro

from lab import cli, rundir
from lab.configs.imitation import PRESETS, ExperimentConfig

STAGES = ("collect", "train", "probe", "eval")
# A run name: a run directory's name and a table column.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: its name (run directory, table column), the
    ``train.imitation`` preset it trains and its own flags (after ``--train-args``)."""

    name: str
    preset: str
    flags: tuple[str, ...] = ()


def parse_run(spec: str) -> RunSpec:
    """``PRESET`` (the run is named after it) or ``NAME=PRESET FLAGS`` (a variant).

    Raises:
      ValueError: on a spec that is neither (a bare preset with flags, a bad name).
    """
    head, sep, rest = spec.partition("=")
    if sep and _NAME.fullmatch(head):
        try:
            words = shlex.split(rest)
        except ValueError as err:
            raise ValueError(f"run {spec!r}: {err}") from None
        if not words:
            raise ValueError(f"run {spec!r} names no preset after '='")
        return RunSpec(head, words[0], tuple(words[1:]))
    if not _NAME.fullmatch(spec):
        raise ValueError(
            f"run {spec!r} is neither a preset nor NAME=PRESET FLAGS (a variant with its own "
            "name, letters, digits, '.', '_' and '-')"
        )
    return RunSpec(spec, spec)


@dataclasses.dataclass(frozen=True)
class CampaignConfig:
    """Collect, train side by side and evaluate a set of imitation presets.

    Attributes:
      presets: runs to compare: ``train.imitation`` presets, or ``NAME=PRESET FLAGS``
        for a variant of one under its own name, with its own flags.
      out: campaign directory.
      train_args: ``train.imitation`` flags for every run, one string
        (``"--train.max-minutes 15 --data.frame-cache"``).
      suites: robustness suites to evaluate every run on.
      episodes: episodes per seed and condition.
      seeds: evaluation seeds.
      eval_args: further ``eval.robustness`` flags, one string (``"--steps 100"``).
      jobs: collection and evaluation processes at once.
      train_jobs: training processes at once; 0 trains every preset at once.
      stages: stages to run, of ``collect``, ``train``, ``probe``, ``eval``.
      dry_run: print every stage's commands and run none.
    """

    presets: Annotated[tuple[str, ...], tyro.conf.Positional]
    out: pathlib.Path = pathlib.Path("runs/campaign")
    train_args: str = ""
    suites: tuple[str, ...] = ()
    episodes: int = 100
    seeds: int = 3
    eval_args: str = ""
    jobs: int = 8
    train_jobs: int = 0
    stages: tuple[str, ...] = STAGES
    dry_run: bool = False

    @property
    def runs(self) -> tuple[RunSpec, ...]:
        """The runs, parsed (ValueError on a bad one)."""
        return tuple(parse_run(p) for p in self.presets)

    def validate(self) -> None:
        """ValueError on flags that cannot work (before any process starts)."""
        if not self.presets:
            raise ValueError("give at least one preset")
        runs = self.runs
        unknown = [r.preset for r in runs if r.preset not in PRESETS]
        if unknown:
            raise ValueError(f"unknown preset(s) {unknown}; presets: {', '.join(sorted(PRESETS))}")
        names = [r.name for r in runs]
        if len(set(names)) != len(names):
            raise ValueError(f"a run name is given twice: {names}")
        bad = [s for s in self.stages if s not in STAGES]
        if bad:
            raise ValueError(f"unknown stage(s) {bad}; stages: {', '.join(STAGES)}")
        if self.jobs < 1 or self.train_jobs < 0 or self.episodes < 1 or self.seeds < 1:
            raise ValueError("--jobs, --episodes and --seeds must be >= 1, --train-jobs >= 0")
        if "eval" in self.stages and not self.suites:
            raise ValueError("the eval stage needs --suites (or leave it out of --stages)")
        flags = [*shlex.split(self.train_args), *(f for r in runs for f in r.flags)]
        if any(a.split("=")[0] == "--run-dir" for a in flags):
            raise ValueError("--train-args and run flags must not set --run-dir: runs go to "
                             "OUT/runs/NAME")  # fmt: skip
        from lab import suites as suites_lib

        unknown = [s for s in self.suites if s not in suites_lib.SUITES]
        if unknown:
            raise ValueError(f"unknown suite(s) {unknown}; suites: {', '.join(suites_lib.names())}")


@dataclasses.dataclass(frozen=True)
class Command:
    """One child process of a stage."""

    stage: str
    name: str
    argv: tuple[str, ...]

    @property
    def log_name(self) -> str:
        return f"{self.stage}-{self.name}.log".replace("/", "_")


def cli_args(cfg: Any) -> list[str]:
    """Flags that make ``tyro.cli(type(cfg))`` return ``cfg``: each field that differs
    from its default, booleans as ``--name`` / ``--no-name``."""
    args: list[str] = []
    default = type(cfg)()
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if value == getattr(default, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            args += [flag, *map(str, value)]
        else:
            args += [flag, str(value)]
    return args


def resolve(preset: str, train_args: str, name: str | None = None) -> ExperimentConfig:
    """The preset's config with ``train_args`` applied, as ``train.imitation`` sees it."""
    try:
        return tyro.cli(ExperimentConfig, default=PRESETS[preset](), args=shlex.split(train_args))
    except SystemExit as err:  # tyro printed what is wrong with the flags
        raise ValueError(f"flags {train_args!r} do not parse for {name or preset}") from err


def run_args(cfg: CampaignConfig, run: RunSpec) -> list[str]:
    """The run's ``train.imitation`` flags: ``--train-args``, then its own (which win)."""
    return [*shlex.split(cfg.train_args), *run.flags]


def resolve_runs(cfg: CampaignConfig) -> dict[str, ExperimentConfig]:
    """Every run's config by run name, after ``cfg.validate()``; ValueError on bad flags."""
    cfg.validate()
    return {r.name: resolve(r.preset, shlex.join(run_args(cfg, r)), r.name) for r in cfg.runs}


def run_dir(cfg: CampaignConfig, name: str) -> pathlib.Path:
    return cfg.out / "runs" / name


def collect_commands(configs: dict[str, ExperimentConfig]) -> list[Command]:
    """One ``train.collect`` per store that some preset needs and that does not exist,
    with the most episodes any of them reads (each reads the first ``num_demos``).
    Two presets that want one store collected otherwise (seed, noise, length) are
    refused."""
    from lab import imitation

    wanted: dict[pathlib.Path, Any] = {}
    for preset, exp in configs.items():
        for task in exp.task_names:
            want = imitation.collect_config(exp, task)
            have = wanted.setdefault(want.out, want)
            if dataclasses.replace(have, views=0, episodes=0) != dataclasses.replace(
                want, views=0, episodes=0
            ):
                raise ValueError(
                    f"{preset} wants the store {want.out} collected otherwise than another "
                    f"preset ({want} vs {have}); give them one --data.* setting"
                )
            wanted[want.out] = dataclasses.replace(have, episodes=max(have.episodes, want.episodes))
    return [
        Command("collect", c.env, (sys.executable, "-m", "train.collect", *cli_args(c)))
        for path, c in wanted.items()
        if not (path / "manifest.json").exists()
    ]


def train_commands(cfg: CampaignConfig) -> list[Command]:
    """``train.imitation PRESET --run-dir OUT/runs/NAME`` plus the run's flags, each."""
    base = (sys.executable, "-m", "train.imitation")
    return [
        Command(
            "train",
            r.name,
            (*base, r.preset, "--run-dir", str(run_dir(cfg, r.name)), *run_args(cfg, r)),
        )
        for r in cfg.runs
    ]


def probe_commands(cfg: CampaignConfig, configs: dict[str, ExperimentConfig]) -> list[Command]:
    """``eval.probe OUT/runs/NAME --out OUT/probe/NAME`` for every run with cameras."""
    return [
        Command(
            "probe",
            p,
            (
                sys.executable,
                "-m",
                "eval.probe",
                str(run_dir(cfg, p)),
                "--out",
                str(cfg.out / "probe" / p),
            ),
        )
        for p, exp in configs.items()
        if exp.obs_mode != "state"  # resolve gives a policy cameras unless it sees state
    ]


def eval_commands(
    cfg: CampaignConfig, configs: dict[str, ExperimentConfig], suite: str
) -> tuple[list[Command], Command]:
    """The suite's parallel calls (per task of multi-task runs, per single-task run) and
    the last call that writes the runs' tables side by side."""
    tasks = {exp.task_names for exp in configs.values()}
    kinds = {exp.multitask for exp in configs.values()}
    if len(tasks) != 1 or len(kinds) != 1:
        raise ValueError(
            f"the presets train on different tasks ({sorted(map(list, tasks))}); a "
            "campaign compares runs over the same tasks"
        )
    out = cfg.out / "robustness" / suite
    common = ("--suite", suite, "--episodes", str(cfg.episodes), "--seeds", str(cfg.seeds),
              *shlex.split(cfg.eval_args))  # fmt: skip
    base = (sys.executable, "-m", "eval.robustness")
    names = [r.name for r in cfg.runs]
    dirs = tuple(str(run_dir(cfg, n)) for n in names)
    if kinds == {True}:
        (task_names,) = tasks
        parts = [
            Command(
                "eval", f"{suite}-{t}", (*base, *dirs, *common, "--out", str(out), "--tasks", t)
            )  # fmt: skip
            for t in task_names
        ]
        return parts, Command("eval", f"{suite}-tables", (*base, *dirs, *common, "--out", str(out)))
    parts = [
        Command("eval", f"{suite}-{n}", (*base, d, *common, "--out", str(out / n)))
        for n, d in zip(names, dirs, strict=True)
    ]
    merged = (*base, "--merge", *(str(out / n) for n in names), "--out", str(out))
    return parts, Command("eval", f"{suite}-tables", merged)


class Ledger:
    """``campaign.json``: every command run, its exit status and seconds; a command that
    succeeded once is skipped when the campaign runs again."""

    def __init__(self, path: pathlib.Path, cfg: CampaignConfig):
        self.path = path
        old = json.loads(path.read_text()) if path.is_file() else {}
        self.data = {
            "config": rundir.as_json(cfg),
            "commands": old.get("commands", []),
        }

    def done(self, cmd: Command) -> bool:
        return any(c["argv"] == list(cmd.argv) and c["rc"] == 0 for c in self.data["commands"])

    def record(self, cmd: Command, rc: int, seconds: float, log: pathlib.Path) -> None:
        self.data["commands"].append({"stage": cmd.stage, "name": cmd.name, "argv": list(cmd.argv),
                                      "rc": rc, "seconds": round(seconds, 1), "log": str(log),
                                      "finished": time.strftime("%Y-%m-%d %H:%M:%S")})  # fmt: skip
        self.path.write_text(json.dumps(self.data, indent=2) + "\n")


def child_env(out: pathlib.Path | None = None) -> dict[str, str]:
    """The children's environment: several processes share one accelerator, so none
    takes most of its memory up front. With ``out``, the children share a persistent
    compilation cache in ``out/xla_cache`` (unless ``JAX_COMPILATION_CACHE_DIR`` is
    set): a command run again, after a failure or to resume, loads its programs
    instead of compiling them for minutes."""
    env = dict(os.environ)
    env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    env.setdefault("PYTHONUNBUFFERED", "1")
    if out is not None:
        env.setdefault("JAX_COMPILATION_CACHE_DIR", str(out / "xla_cache"))
    return env


def run_commands(commands: list[Command], jobs: int, ledger: Ledger, logs: pathlib.Path,
                 say=print, env: dict[str, str] | None = None) -> list[Command]:  # fmt: skip
    """Runs the commands, ``jobs`` at a time, each logging to ``logs/`` with ``env``
    (default :func:`child_env`); returns those that failed. Commands the ledger has
    seen succeed are skipped."""
    logs.mkdir(parents=True, exist_ok=True)
    todo = [c for c in commands if not ledger.done(c)]
    for c in commands:
        if c not in todo:
            say(f"{c.stage} {c.name}: done in an earlier call, skipped")
    running: list[tuple[Command, subprocess.Popen, float, Any]] = []
    failed: list[Command] = []
    try:
        while todo or running:
            while todo and len(running) < jobs:
                cmd = todo.pop(0)
                log = (logs / cmd.log_name).open("a")
                log.write(f"$ {shlex.join(cmd.argv)}\n")
                log.flush()
                proc = subprocess.Popen(cmd.argv, stdout=log, stderr=subprocess.STDOUT,
                                        env=env or child_env())  # fmt: skip
                running.append((cmd, proc, time.perf_counter(), log))
                say(f"{cmd.stage} {cmd.name}: started (log {logs / cmd.log_name})")
            time.sleep(0.5)
            for item in list(running):
                cmd, proc, t0, log = item
                rc = proc.poll()
                if rc is None:
                    continue
                running.remove(item)
                log.close()
                seconds = time.perf_counter() - t0
                ledger.record(cmd, rc, seconds, logs / cmd.log_name)
                say(f"{cmd.stage} {cmd.name}: {'done' if rc == 0 else f'FAILED (exit {rc})'} "
                    f"after {seconds:.0f} s")  # fmt: skip
                if rc != 0:
                    failed.append(cmd)
    finally:  # interrupted (Ctrl-C): stop the children too; their runs resume next time
        for _, proc, _, log in running:
            proc.terminate()
            log.close()
    return failed


def _log_tail(path: pathlib.Path, lines: int = 15) -> str:
    text = path.read_text(errors="replace").splitlines() if path.is_file() else []
    return "\n".join(text[-lines:])


def start_gpu_log(out: pathlib.Path) -> subprocess.Popen | None:
    """``nvidia-smi`` sampling utilisation and memory every 5 s into
    ``gpu_utilization.csv``, where it exists."""
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None
    f = (out / "gpu_utilization.csv").open("a")
    return subprocess.Popen(
        [exe, "--query-gpu=timestamp,index,utilization.gpu,memory.used", "--format=csv",
         "-l", "5"], stdout=f, stderr=subprocess.DEVNULL)  # fmt: skip


# How running out of device memory reads in a child's log: XLA's allocator, the CUDA
# driver, or (seen on an H100 shared by ten evaluations) a solver handle that could not
# be created because the card was full.
_OUT_OF_MEMORY = ("RESOURCE_EXHAUSTED", "CUDA_ERROR_OUT_OF_MEMORY", "out of memory",
                  "gpusolverDnCreate(&handle) failed")  # fmt: skip


def ran_out_of_memory(log: pathlib.Path) -> bool:
    """Whether the last attempt in ``log`` (the text after its last ``$ command`` line)
    failed for want of device memory."""
    if not log.is_file():
        return False
    text = log.read_text(errors="replace")
    last = text.rfind("\n$ ")
    attempt = text[last + 1 :] if last >= 0 else text
    return any(marker in attempt for marker in _OUT_OF_MEMORY)


def run_stage(name: str, commands: list[Command], jobs: int, ledger: Ledger,
              logs: pathlib.Path, say=print, env: dict[str, str] | None = None) -> None:  # fmt: skip
    """Runs one stage's commands, ``jobs`` at a time. Children that ran out of device
    memory beside the others run again, half as many at once, down to one at a time
    (each resumes where it can: training from its checkpoint, evaluation per task).
    Raises RuntimeError with the end of each log if any command still fails."""
    failed = run_with_retries(name, commands, jobs, ledger, logs, say, env)
    if failed:
        raise stage_failure(name, failed, logs)


def run_with_retries(name: str, commands: list[Command], jobs: int, ledger: Ledger,
                     logs: pathlib.Path, say=print,
                     env: dict[str, str] | None = None) -> list[Command]:  # fmt: skip
    """:func:`run_stage` without the raise: returns the commands that still failed."""
    failed = run_commands(commands, jobs, ledger, logs, say, env)
    while jobs > 1 and (short := [c for c in failed if ran_out_of_memory(logs / c.log_name)]):
        jobs = max(1, min(jobs // 2, len(short) - 1))
        say(f"{name}: {len(short)} process(es) ran out of device memory beside the others; "
            f"running them again, {jobs} at once")  # fmt: skip
        failed = [c for c in failed if c not in short]
        failed += run_commands(short, jobs, ledger, logs, say, env)
    return failed


def stage_failure(name: str, failed: list[Command], logs: pathlib.Path) -> RuntimeError:
    """The error naming the failed commands of a stage, with the end of each log."""
    tails = "\n\n".join(f"{c.stage} {c.name} ({logs / c.log_name}):\n"
                        f"{_log_tail(logs / c.log_name)}" for c in failed)  # fmt: skip
    return RuntimeError(f"{len(failed)} command(s) of the {name} stage failed:\n{tails}")


def campaign(cfg: CampaignConfig, say=print) -> dict[str, Any]:
    """Runs the stages; returns ``{"tables": {suite: dir}, "seconds": s}``. Raises
    ValueError (before starting anything) on bad flags or presets that do not fit
    together, and RuntimeError naming the failed commands after a stage."""
    configs = resolve_runs(cfg)
    for exp in configs.values():
        exp.validate()
    evals = {s: eval_commands(cfg, configs, s) for s in cfg.suites} if "eval" in cfg.stages else {}
    probes = probe_commands(cfg, configs) if "probe" in cfg.stages else []
    # Evaluation calls first: with few --jobs, the tables' inputs come before diagnostics.
    after = [c for parts, _ in evals.values() for c in parts] + probes
    after_name = " + ".join(n for n, todo in (("eval", evals), ("probe", probes)) if todo)
    if cfg.dry_run:
        plan = [("collect", collect_commands(configs)), ("train", train_commands(cfg))]
        plan = [(n, cmds) for n, cmds in plan if n in cfg.stages]
        plan += [(after_name, after)] if after else []
        plan += [(f"tables {s}", [tables]) for s, (_, tables) in evals.items()]
        for name, commands in plan:
            say(f"== {name}: {len(commands)} process(es)")
            for c in commands:
                say(shlex.join(c.argv))
        return {"tables": {}, "seconds": 0.0}
    cfg.out.mkdir(parents=True, exist_ok=True)
    ledger, logs, env = Ledger(cfg.out / "campaign.json", cfg), cfg.out / "logs", child_env(cfg.out)
    gpu_log = start_gpu_log(cfg.out)
    t0 = time.perf_counter()

    def header(name: str, commands: list[Command], jobs: int) -> None:
        say(f"== {name}: {len(commands)} process(es), {jobs} at once "
            f"(+{time.perf_counter() - t0:.0f} s)")  # fmt: skip

    def stage(name: str, commands: list[Command], jobs: int) -> None:
        header(name, commands, jobs)
        run_stage(name, commands, jobs, ledger, logs, say, env)

    probe_failure = None
    try:
        if "collect" in cfg.stages:
            stage("collect", collect_commands(configs), cfg.jobs)
        if "train" in cfg.stages:
            stage("train", train_commands(cfg), cfg.train_jobs or len(cfg.presets))
        if after:
            header(after_name, after, cfg.jobs)
            failed = run_with_retries(after_name, after, cfg.jobs, ledger, logs, say, env)
            if any(c.stage != "probe" for c in failed):
                raise stage_failure(after_name, failed, logs)
            if failed:  # only probes, a diagnostic: they must not cost the tables
                probe_failure = stage_failure("probe", failed, logs)
                say(f"{probe_failure}\nthe evaluation goes on; the campaign fails at its end")
        for suite, (_, tables) in evals.items():
            stage(f"tables {suite}", [tables], 1)
    finally:
        if gpu_log is not None:
            gpu_log.terminate()
    if probe_failure is not None:
        raise RuntimeError(f"{probe_failure}\n(every other stage ran; the same command "
                           "runs the failed probes again)")  # fmt: skip
    tables = {s: str(cfg.out / "robustness" / s) for s in evals}
    say(f"campaign done in {time.perf_counter() - t0:.0f} s; tables: "
        + ", ".join(f"{d}/table.md" for d in tables.values()))  # fmt: skip
    return {"tables": tables, "seconds": time.perf_counter() - t0}


# Flags whose value is itself a string of flags.
FLAG_STRING_FLAGS = ("--train-args", "--eval-args")


def join_flag_strings(argv: Sequence[str]) -> list[str]:
    """``--train-args "--x 1"`` rewritten as ``--train-args=--x 1`` (same for ``--eval-args``).

    A value that starts with ``-`` would otherwise be read as a flag of its own
    (argparse's rule, which tyro follows) and the flag reported as missing its value.
    """
    out, i = [], 0
    while i < len(argv):
        if argv[i] in FLAG_STRING_FLAGS and i + 1 < len(argv):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main() -> None:
    cfg = tyro.cli(CampaignConfig, args=join_flag_strings(sys.argv[1:]))
    with cli.error_tail(RuntimeError):
        campaign(cfg)


if __name__ == "__main__":
    main()
