"""Transfer tests of trained insertion agents (MVDeepMDP Sec. IV-C, IV-D, IV-F; Tables I-III).

Example::

    python -m eval.rl_robustness runs/insertion-mvdeepmdp-gpoe --suite insertion-layouts
    python -m eval.rl_robustness runs/insertion-sac runs/insertion-mvdeepmdp-gpoe \\
        --suite insertion-parts --episodes 100 --out reports/parts

A suite is a list of insertion variants: ``insertion-layouts`` (PCB layouts 1-3
with part 1; Table I reports 2 and 3), ``insertion-parts`` (part types 2-7 on
layout 1; Table II) and ``insertion-blocks`` (3D-printed blocks 1-6 on the
mockup; Table III). A variant changes the compiled MJX model, so each
condition gets its own model; conditions whose models share one structure (the
layouts of a part, blocks with the same peg grid) are stacked by
``envs.insertion.env.stack_models`` and share one compiled rollout that takes
the model as an argument. Episodes come from the "eval" seed split (the same
initial poses in every condition), start at the run's ``env.start_height``
(20 mm), act deterministically and, for PAD runs, adapt the encoder at test
time. Per condition: success rate and mean insertion time of the successful
trials, as in the paper, plus return and the failure causes.

Runs evaluated apart (in parallel processes, one per run or per set of
``--conditions``, or on different machines) join into one report with
``--merge DIR ...  --out DIR``, which reads their ``results.json``.

Outputs (``RUN_DIR/robustness/<suite>/`` or ``--out``): ``paper_table.md``
(methods x conditions, success rate [%] and mean time [s], the layout of
Tables I-III), and through ``eval.report``: ``results.json``, ``table.md``,
``results.csv``, ``timing.json`` (and ``success.png`` with ``--plots``).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from typing import Annotated, Any

import jax
import numpy as np
import tyro
from tqdm import tqdm

from eval import report
from lab import cli
from lab import rl as rl_lab
from lab.policy import load_policy
from mjxrobust.fileio import atomic_write_text
from mjxrobust.rollout import episode_keys

# suite -> (description, ((condition name, label, InsertionConfig overrides), ...))
SUITES: dict[str, tuple[str, tuple[tuple[str, str, dict[str, int]], ...]]] = {
    "insertion-layouts": (
        "Robustness to the PCB layout (part 1; MVDeepMDP Table I)",
        tuple((f"layout-{i}", f"Layout {i}", {"layout": i, "part": 1, "block": 0})
              for i in (1, 2, 3)),
    ),
    "insertion-parts": (
        "Transfer to unseen electronic part types (layout 1; MVDeepMDP Table II)",
        tuple((f"part-{i}", f"Type {i}", {"part": i, "layout": 1, "block": 0})
              for i in range(2, 8)),
    ),
    "insertion-blocks": (
        "Transfer to 3D-printed blocks on the test mockup (MVDeepMDP Table III)",
        tuple((f"block-{i}", f"Block {i}", {"block": i}) for i in range(1, 7)),
    ),
}  # fmt: skip

# Preset name -> the paper's method label.
METHOD_LABELS = {
    "insertion-sac": "SAC",
    "insertion-drq": "DrQ",
    "insertion-svea": "SVEA",
    "insertion-pad": "PAD",
    "insertion-deepmdp": "DeepMDP",
    "insertion-dbc": "DBC",
    "insertion-mvdeepmdp-poe": "MVDeepMDP (PoE)",
    "insertion-mvdeepmdp-gpoe": "MVDeepMDP (gPoE)",
    "insertion-mvdeepmdp-concat": "MVDeepMDP (concat. states)",
    "insertion-mvdeepmdp-concat-symlog": "MVDeepMDP (concat. states, symlog)",
    "insertion-sac-state": "SAC (states only)",
}


@dataclasses.dataclass(frozen=True)
class RLRobustnessConfig:
    """Transfer evaluation of ``python -m train.rl`` runs.

    Attributes:
      run_dirs: run directories of ``python -m train.rl``.
      suite: "insertion-layouts", "insertion-parts" or "insertion-blocks".
      episodes: trials per seed and condition (the paper: 100).
      seeds: evaluation seeds; seed i is ``seed + i`` of the "eval" split.
      seed: first evaluation seed.
      steps: env steps per trial; 0 = the run's evaluation length.
      conditions: evaluate only these conditions of the suite (default all).
      out: output directory; default ``RUN_DIR/robustness/<suite>`` (one run only).
      batch_size: trials per jitted call; 0 runs all trials of a seed at once.
      pad_adaptation: PAD runs adapt their encoder during the trials.
      plots: also write ``success.png`` (needs matplotlib).
      fast_compile: compile with XLA's backend optimisation off (faster CPU compiles).
      merge: instead of evaluating, join these earlier outputs of one suite into one
        report in ``--out`` (no run directories then).
    """

    run_dirs: Annotated[tuple[pathlib.Path, ...], tyro.conf.Positional] = ()
    suite: str = "insertion-layouts"
    episodes: int = 100
    seeds: int = 1
    seed: int = 0
    steps: int = 0
    conditions: tuple[str, ...] = ()
    out: pathlib.Path | None = None
    batch_size: int = 0
    pad_adaptation: bool = True
    plots: bool = False
    fast_compile: bool = False
    merge: tuple[pathlib.Path, ...] = ()

    def validate(self) -> None:
        """ValueError on flags that cannot work."""
        if self.merge:
            if self.run_dirs or self.out is None:
                raise ValueError(
                    "--merge joins earlier outputs: pass --out DIR and no run directories"
                )
            return
        if not self.run_dirs:
            raise ValueError("give at least one run directory")
        if self.suite not in SUITES:
            raise ValueError(f"unknown suite {self.suite!r}; suites: {', '.join(sorted(SUITES))}")
        if self.episodes < 1 or self.seeds < 1:
            raise ValueError("--episodes and --seeds must be >= 1")
        if self.steps < 0 or self.batch_size < 0:
            raise ValueError("--steps and --batch-size must be >= 0")
        if len(self.run_dirs) > 1 and self.out is None:
            raise ValueError("several runs are compared in one report: pass --out DIR")


def suite_conditions(cfg: RLRobustnessConfig) -> list[tuple[str, str, dict[str, int]]]:
    """The suite's conditions, restricted to ``--conditions`` (in the suite's order)."""
    conds = list(SUITES[cfg.suite][1])
    names = [c[0] for c in conds]
    unknown = [n for n in cfg.conditions if n not in names]
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown} in suite {cfg.suite}; "
                         f"conditions: {', '.join(names)}")  # fmt: skip
    return [c for c in conds if not cfg.conditions or c[0] in cfg.conditions]


def model_groups(envs: list[Any]) -> list[tuple[list[int], list[Any]]]:
    """Condition indices grouped by model family (``lab.rl.family``), with each
    condition's MJX model: one compiled rollout serves a group, and the training run's
    own evaluation compiled the same program for its variant's family."""
    by_family: dict[tuple, list[int]] = {}
    for i, e in enumerate(envs):
        by_family.setdefault(rl_lab.family(e.config), []).append(i)
    return [(idx, [rl_lab.family_model(envs[i].config) for i in idx])
            for idx in by_family.values()]  # fmt: skip


def _per_seed(ep: dict[str, np.ndarray], seed: int) -> dict[str, Any]:
    s = rl_lab.summarize(ep)
    steps = ep["success_step"][ep["success"]]
    return {
        "seed": seed,
        "episodes": s["episodes"],
        "success": s["success_rate"],
        "time_to_success": float(steps.mean()) if steps.size else None,
        "insertion_time_s": s["mean_insertion_time_s"],
        "episode_return": s["episode_return"],
        "left_workspace": s["left_workspace_rate"],
        "force_exceeded": s["force_exceeded_rate"],
    }


def _aggregate(per_seed: list[dict[str, Any]], pooled: dict[str, np.ndarray]) -> tuple:
    mean, std = {}, {}
    for k in per_seed[0]:
        if k in ("seed", "episodes"):
            continue
        vals = [s[k] for s in per_seed if s[k] is not None]
        mean[k] = float(np.mean(vals)) if vals else None
        std[k] = float(np.std(vals)) if vals else None
    times = pooled["insertion_time"][pooled["success"]]  # over every successful trial
    mean["insertion_time_s"] = float(times.mean()) if times.size else None
    return mean, std


def evaluate_run(cfg: RLRobustnessConfig, run_dir: pathlib.Path, conds, bar) -> tuple:
    """``(name, info, results per condition, timing)`` of one run over the conditions."""
    loaded = load_policy(run_dir, kind="rl")
    exp, agent, step = loaded.config, loaded.agent, loaded.step
    envs = [rl_lab.make_env(exp, **over) for _, _, over in conds]
    steps = cfg.steps or rl_lab.eval_steps(exp)
    pad = exp.agent.objective == "pad" and cfg.pad_adaptation
    batch = min(cfg.batch_size or cfg.episodes, cfg.episodes)
    options = rl_lab.FAST_COMPILE if cfg.fast_compile else None
    results, timing = {}, {"compile_seconds": 0.0, "conditions": {}}
    for idx, models in model_groups(envs):
        fn = rl_lab.make_episode_eval(envs[idx[0]], steps, pad)
        t0 = time.perf_counter()
        keys = episode_keys(cfg.seed, "eval", 0, batch)
        compiled = jax.jit(fn).lower(agent, models[0], keys).compile(options)
        timing["compile_seconds"] += time.perf_counter() - t0
        for i, model in zip(idx, models, strict=True):
            name = conds[i][0]
            bar.set_postfix_str(f"{run_dir.name}: {name}")
            t0 = time.perf_counter()
            eps = [rl_lab.run_episodes(compiled, agent, model, cfg.seed + s, cfg.episodes, batch)
                   for s in range(cfg.seeds)]  # fmt: skip
            per_seed = [_per_seed(ep, cfg.seed + s) for s, ep in enumerate(eps)]
            pooled = {k: np.concatenate([ep[k] for ep in eps]) for k in eps[0]}
            mean, std = _aggregate(per_seed, pooled)
            results[name] = {"per_seed": per_seed, "mean": mean, "std": std}
            timing["conditions"][name] = {"seconds": time.perf_counter() - t0}
            bar.update(1)
    info = {
        "name": run_dir.resolve().name,
        "run_dir": str(run_dir),
        "experiment": exp.name,
        "method": METHOD_LABELS.get(exp.name, exp.name),
        "policy": exp.agent.objective,
        "obs_mode": "image" if exp.agent.uses_images else "state",
        "checkpoint_step": step,
        "pad_adaptation": pad,
        "steps": steps,
    }
    return info, results, timing


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}"


def _sec(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def paper_table(result: dict) -> str:
    """Methods as rows, conditions as columns: success rate [%], then mean time [s]."""
    conds = result["conditions"]
    header = "| Method | " + " | ".join(c["label"] for c in conds) + " |"
    rule = "| --- |" + " --- |" * len(conds)
    lines = [
        f"# {result['suite']}",
        "",
        f"{result['description']}. {result['episodes_per_seed']} trials x "
        f"{len(result['seeds'])} seed(s) per condition (eval split); mean time over the "
        "successful trials; n/a: no success.",
        "",
    ]
    for title, metric, fmt in (
        ("Success rate [%]", "success", _pct),
        ("Mean time [s]", "insertion_time_s", _sec),
    ):
        lines += [f"### {title}", "", header, rule]
        for r in result["runs"]:
            cells = [fmt(r["results"][c["name"]]["mean"][metric]) for c in conds]
            lines.append(f"| {r['method']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_reports(out_dir: pathlib.Path, result: dict, timing: dict, plots: bool) -> None:
    """``eval.report``'s files and ``paper_table.md`` of one suite's ``result``."""
    report.write_all(out_dir, result, timing, plots=plots)
    atomic_write_text(pathlib.Path(out_dir) / "paper_table.md", paper_table(result))


def robustness(cfg: RLRobustnessConfig, progress: bool = True) -> dict[str, Any]:
    """Evaluates every run on the suite and writes the reports; returns ``results.json``'s dict."""
    cfg.validate()
    run_dirs = [pathlib.Path(d) for d in cfg.run_dirs]
    for d in run_dirs:
        rl_lab.load_config(d)  # bad directories fail before anything compiles
    conds = suite_conditions(cfg)
    description = SUITES[cfg.suite][0]
    out_dir = cfg.out or run_dirs[0] / "robustness" / cfg.suite
    bar = tqdm(total=len(run_dirs) * len(conds), unit="cond", desc=f"robustness {cfg.suite}",
               disable=not progress)  # fmt: skip
    t0, runs_out, timing = time.perf_counter(), [], {}
    for d in run_dirs:
        info, results, tm = evaluate_run(cfg, d, conds, bar)
        runs_out.append({**info, "results": results})
        timing[info["name"]] = tm
    bar.close()
    result = {
        "version": report.VERSION,
        "suite": cfg.suite,
        "task": rl_lab.TASK,
        "description": description,
        "episodes_per_seed": cfg.episodes,
        "seeds": [cfg.seed + s for s in range(cfg.seeds)],
        "split": "eval",
        "steps": runs_out[0]["steps"],
        "conditions": [
            {
                "name": n,
                "label": lbl,
                "variant": over,
                "factors": [],
                "mask": None,
                "axis": None,
                "level": 0.0,
            }
            for n, lbl, over in conds
        ],  # fmt: skip
        "runs": runs_out,
    }
    seconds = time.perf_counter() - t0
    timing = {"runs": timing, "seconds": seconds, "device": jax.devices()[0].device_kind}
    write_reports(out_dir, result, timing, cfg.plots)
    if progress:
        print(f"{cfg.suite}: {len(conds)} conditions x {len(run_dirs)} run(s) in {seconds:.1f} s; "
              f"reports in {out_dir}")  # fmt: skip
    return result


_SAME_IN_MERGE = ("suite", "episodes_per_seed", "seeds", "split", "steps")


def merge_results(parts: list[dict]) -> dict[str, Any]:
    """``report.merge_results`` over insertion outputs, conditions in the suite's order."""
    if parts and parts[0]["suite"] not in SUITES:
        raise ValueError(f"{parts[0]['suite']!r} is not an insertion suite; suites: "
                         f"{', '.join(sorted(SUITES))}")  # fmt: skip
    order = [n for n, _, _ in SUITES[parts[0]["suite"]][1]] if parts else None
    return report.merge_results(parts, _SAME_IN_MERGE, order)


def merge(cfg: RLRobustnessConfig, progress: bool = True) -> dict[str, Any]:
    """``--merge``: reads each directory's results.json (and timing.json) and writes the
    joined report to ``--out``."""
    cfg.validate()
    parts, timings = report.read_outputs(list(cfg.merge))
    result = merge_results(parts)
    write_reports(cfg.out, result, {"merged": timings}, cfg.plots)
    if progress:
        print(f"{result['suite']}: {len(result['conditions'])} conditions x "
              f"{len(result['runs'])} run(s) merged from {len(parts)} outputs into {cfg.out}")  # fmt: skip
    return result


def main() -> None:
    cfg = tyro.cli(RLRobustnessConfig)
    with cli.error_tail():
        merge(cfg) if cfg.merge else robustness(cfg)


if __name__ == "__main__":
    main()
