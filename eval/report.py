"""Reports of a robustness evaluation: JSON, a paper-style Markdown table, CSV, plots, videos.

``results_dict`` assembles the deterministic ``results.json`` content (no
timings, no dates), ``write_all`` writes every report from it, and
``save_video_grid`` writes a GIF of several episodes with every camera.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import re
from typing import Any

import numpy as np

from envs import registry
from eval import outside
from mjxrobust import metrics as metrics_lib
from mjxrobust import viz
from mjxrobust.fileio import atomic_write_text

VERSION = 1
# Metric -> (heading, higher is better).
METRIC_INFO = {
    "success": ("Success rate", True),
    "success_ever": ("Success at any step", True),
    "success_cov95": ("success_cov95: coverage > 0.95 at any step (the benchmark's rule)", True),
    "max_coverage": ("max_coverage: mean of each episode's largest coverage", True),
    "dp_score": ("dp_score: mean max of min(coverage / 0.95, 1) (Diffusion Policy's)", True),
    "final_coverage": ("Final coverage", True),
    "mu1": ("mu1 (motion detection)", True),
    "mu2t": ("mu2t (translation accuracy)", True),
    "mu2r": ("mu2r (rotation accuracy)", True),
    "mu3": ("mu3 (time within target)", True),
    "time_to_success": ("Mean steps to success", False),
}


def heading(metric: str, task: str | None = None) -> str:
    """The metric's heading; the task's success rule named in those of its own success
    where another rule's sits beside it (Push-T: "Success rate (2 cm / 10 deg, end of
    episode)")."""
    text, rule = METRIC_INFO[metric][0], success_rule(task)
    if rule and metric == "success":
        return f"{text} ({rule}, end of episode)"
    return f"{text} ({rule})" if rule and metric == "success_ever" else text


def success_rule(task: str | None) -> str:
    """The registered task's success rule in a few words ("" for none or no such task)."""
    return registry.spec(task).success_rule if task in registry.TASKS else ""


def slug(name: str) -> str:
    """A file-name-safe version of a condition name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "condition"


def results_dict(
    cfg, suite, loaded: list, per_run: dict, steps: int, coverage: str | None = None
) -> dict[str, Any]:
    """The content of ``results.json``: settings, conditions and per-run results;
    ``coverage`` names the env's coverage method (recorded when given)."""
    method = {} if coverage is None else {"coverage": coverage}
    return {
        "version": VERSION,
        **method,
        "suite": suite.name,
        "task": suite.task,
        "description": suite.description,
        "episodes_per_seed": cfg.episodes,
        "seeds": [cfg.seed + s for s in range(cfg.seeds)],
        "split": "eval",
        "steps": steps,
        "conditions": [c.describe() for c in suite.conditions],
        "runs": [{**run_entry(r), "results": per_run[r.name]} for r in loaded],
    }


def run_entry(r) -> dict[str, Any]:
    """What ``results.json`` says of one evaluated policy: a run directory's name, path,
    experiment, policy kind, observation mode and checkpoint step; an outside policy's
    (``eval.outside.LoadedOutside.describe``) its ``module:factory`` source, framework,
    env config and horizons, with ``run_dir`` and ``checkpoint_step`` None."""
    if isinstance(r, outside.LoadedOutside):
        return r.describe()
    return {"name": r.name, "run_dir": str(r.run_dir), "experiment": r.config.name,
            "policy": r.policy.kind, "obs_mode": r.config.obs_mode,
            "checkpoint_step": r.step}  # fmt: skip


def _json_safe(x: Any) -> Any:
    """NaN/inf as None, so the file is strict JSON."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _metrics_present(result: dict) -> list[str]:
    first = result["runs"][0]["results"]
    keys = set().union(*(set(r["mean"]) for r in first.values()))
    return [k for k in METRIC_INFO if k in keys]


def _cell(mean: float | None, std: float | None) -> str:
    return "n/a" if mean is None else f"{mean:.3f} ± {std:.3f}"


def _best(values: list[float | None], higher: bool) -> set[int]:
    """Indices of the best mean (ties all bold); none with a single run, and none
    when every run ties, since then no run is better than another."""
    vals = [(i, v) for i, v in enumerate(values) if v is not None]
    if len(values) < 2 or not vals:
        return set()
    target = max(v for _, v in vals) if higher else min(v for _, v in vals)
    best = {i for i, v in vals if np.isclose(v, target, rtol=0, atol=5e-4)}
    return set() if len(best) == len(values) else best


def markdown_table(result: dict, metric: str) -> list[str]:
    """Rows of one table: conditions as rows, one column per run, mean ± std over seeds."""
    higher = METRIC_INFO[metric][1]
    names = [r["name"] for r in result["runs"]]
    title = heading(metric, result.get("task"))
    lines = [f"### {title}", "", "| Condition | " + " | ".join(names) + " |"]
    lines.append("| --- |" + " --- |" * len(names))
    for cond in result["conditions"]:
        cells = [r["results"][cond["name"]] for r in result["runs"]]
        means = [c["mean"].get(metric) for c in cells]
        best = _best(means, higher)
        row = []
        for i, c in enumerate(cells):
            text = _cell(c["mean"].get(metric), c["std"].get(metric))
            row.append(f"**{text}**" if i in best else text)
        lines.append(f"| {cond['label']} | " + " | ".join(row) + " |")
    return lines + [""]


def stl_table(result: dict) -> list[str]:
    """All metrics of every run under each condition (the layout of DINOv2-DP Table II)."""
    metrics = [m for m in ("mu1", "mu2t", "mu2r", "mu3", "success", "success_cov95",
                           "max_coverage", "final_coverage")
               if m in _metrics_present(result)]  # fmt: skip
    rule = success_rule(result.get("task"))
    short = {"success": f"Success ({rule})" if rule else "Success"}
    lines = ["### All metrics per run", ""]
    lines.append("| Condition | Run | " + " | ".join(short.get(m, m) for m in metrics) + " |")
    lines.append("| --- | --- |" + " --- |" * len(metrics))
    for cond in result["conditions"]:
        for j, r in enumerate(result["runs"]):
            cell = r["results"][cond["name"]]
            vals = [_cell(cell["mean"].get(m), cell["std"].get(m)) for m in metrics]
            label = f"*{cond['label']}*" if j == 0 else ""
            lines.append(f"| {label} | {r['name']} | " + " | ".join(vals) + " |")
    return lines + [""]


def write_markdown(path: pathlib.Path, result: dict) -> None:
    """``table.md``: one table per metric (success first), then all metrics per run."""
    n, seeds = result["episodes_per_seed"], result["seeds"]
    lines = [
        f"# Robustness: {result['suite']}",
        "",
        f"{result['description']}. {n} episodes x {len(seeds)} seeds ({seeds}, eval split) "
        f"of {result['steps']} steps per condition; mean ± std over seeds; best in bold.",
        "",
    ]
    for metric in _metrics_present(result):
        lines += markdown_table(result, metric)
    lines += stl_table(result)
    atomic_write_text(path, "\n".join(lines))


def write_csv(path: pathlib.Path, result: dict) -> None:
    """``results.csv``: one row per run, condition and seed."""
    metrics = _metrics_present(result)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "condition", "label", "seed", "episodes", *metrics])
        for r in result["runs"]:
            for cond in result["conditions"]:
                for s in r["results"][cond["name"]]["per_seed"]:
                    vals = ["" if s.get(m) is None else f"{s[m]:.6g}" for m in metrics]
                    w.writerow([r["name"], cond["name"], cond["label"], s["seed"],
                                s["episodes"], *vals])  # fmt: skip


def plot_bars(path: pathlib.Path, result: dict, metric: str) -> None:
    """Grouped bars: one group per condition, one bar per run, error bars = std over seeds."""
    plt = viz.pyplot()
    conds, runs = result["conditions"], result["runs"]
    x = np.arange(len(conds))
    width = 0.8 / len(runs)
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(conds) + 2), 3.6))
    for j, r in enumerate(runs):
        cells = [r["results"][c["name"]] for c in conds]
        mean = [np.nan if c["mean"].get(metric) is None else c["mean"][metric] for c in cells]
        std = [0.0 if c["std"].get(metric) is None else c["std"][metric] for c in cells]
        ax.bar(x + (j - (len(runs) - 1) / 2) * width, mean, width, yerr=std, capsize=2,
               label=r["name"])  # fmt: skip
    ax.set_xticks(x, [c["label"] for c in conds], rotation=30, ha="right", fontsize=8)
    label = heading(metric, result.get("task"))
    ax.set_ylabel(label.split(":")[0])
    ax.set_title(f"{result['suite']}: {label}", fontsize=9)
    if metric in ("success", "final_coverage", *metrics_lib.COVERAGE_KEYS):
        ax.set_ylim(0, 1.05)
    _legend_outside(ax)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _legend_outside(ax) -> None:
    # Beside the axes rather than on them: with several runs an inside legend covers
    # bars and curves (the merged Push-T tables' four runs and two cameras did).
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def noise_curves(result: dict) -> dict[str, list[tuple[float, str]]]:
    """Per noise axis (camera): (noise level, condition name), the nominal at level 0."""
    conds = result["conditions"]
    axes = sorted({c["axis"] for c in conds if c["axis"] is not None})
    nominal = [c for c in conds if c["axis"] is None and not c["factors"] and c["mask"] is None]
    curves = {}
    for a in axes:
        pts = [(c["level"], c["name"]) for c in conds if c["axis"] == a]
        pts += [(0.0, c["name"]) for c in nominal[:1]]
        curves[a] = sorted(pts)
    return curves


def plot_noise(path: pathlib.Path, result: dict) -> bool:
    """Success against noise level 1 - M, one line per run and camera; False if no noise axis."""
    curves = noise_curves(result)
    if not curves:
        return False
    plt = viz.pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D")]
    # Colour names the run and line style the camera, so runs x cameras stay legible.
    for i, r in enumerate(result["runs"]):
        for j, (axis, pts) in enumerate(curves.items()):
            cells = [r["results"][name] for _, name in pts]
            line, marker = styles[j % len(styles)]
            ax.errorbar([lvl for lvl, _ in pts], [c["mean"]["success"] for c in cells],
                        yerr=[c["std"]["success"] for c in cells], marker=marker,
                        linestyle=line, color=colours[i % len(colours)], capsize=2,
                        label=f"{r['name']}: {axis} noisy")  # fmt: skip
    ax.set_xlabel("noise level 1 - M")
    ax.set_ylabel("Success rate")
    ax.set_ylim(-0.02, 1.05)
    ax.set_title(f"{result['suite']}: success against camera noise")
    _legend_outside(ax)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return True


def write_all(
    out_dir: pathlib.Path, result: dict, timing: dict, plots: bool = True
) -> dict[str, pathlib.Path]:
    """Writes results.json, timing.json, table.md, results.csv and (``plots``) the
    PNG plots into ``out_dir``; without plots matplotlib is never imported."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "results": out_dir / "results.json",
        "timing": out_dir / "timing.json",
        "table": out_dir / "table.md",
        "csv": out_dir / "results.csv",
    }
    atomic_write_text(paths["results"], json.dumps(_json_safe(result), indent=2) + "\n")
    atomic_write_text(paths["timing"], json.dumps(_json_safe(timing), indent=2) + "\n")
    write_markdown(paths["table"], result)
    write_csv(paths["csv"], result)
    if not plots:
        return paths
    paths["success_plot"] = out_dir / "success.png"
    plot_bars(paths["success_plot"], result, "success")
    if "final_coverage" in _metrics_present(result):
        paths["coverage_plot"] = out_dir / "coverage.png"
        plot_bars(paths["coverage_plot"], result, "final_coverage")
    if "success_cov95" in _metrics_present(result):
        paths["success_cov95_plot"] = out_dir / "success_cov95.png"
        plot_bars(paths["success_cov95_plot"], result, "success_cov95")
    if plot_noise(out_dir / "noise.png", result):
        paths["noise_plot"] = out_dir / "noise.png"
    return paths


def read_outputs(dirs: list[pathlib.Path]) -> tuple[list[dict], dict[str, Any]]:
    """The ``results.json`` of each output directory, and its ``timing.json`` (None where
    absent) by directory; ValueError naming a directory without results."""
    parts, timings = [], {}
    for d in dirs:
        path = pathlib.Path(d) / "results.json"
        if not path.is_file():
            raise ValueError(f"{path} does not exist: --merge takes output directories of "
                             "this command")  # fmt: skip
        parts.append(json.loads(path.read_text()))
        tpath = pathlib.Path(d) / "timing.json"
        timings[str(d)] = json.loads(tpath.read_text()) if tpath.is_file() else None
    return parts, timings


def _where(r: dict) -> str:
    """A results.json run entry's run directory, or an outside policy's source."""
    return str(r.get("run_dir") or r.get("source") or r.get("name"))


def merge_results(
    parts: list[dict], same: tuple[str, ...], order: list[str] | None = None
) -> dict[str, Any]:
    """One suite's ``results.json`` dicts, evaluated apart (other processes, machines or
    days), as one: runs side by side, a run split over several parts (by
    ``--conditions``) joined.

    Conditions follow ``order`` (condition names, the suite's order) where given, else
    their first appearance over the parts. A run is one (name, run directory,
    checkpoint step); two runs of one name (the same preset trained twice) get their
    checkpoint step appended. ValueError when the parts differ in any ``same`` key,
    define one condition differently, hold one run's condition twice, or when a run
    lacks a condition another part has.
    """
    if not parts:
        raise ValueError("nothing to merge")
    for p in parts:
        if "tasks" in p or "runs" not in p or "conditions" not in p:
            raise ValueError(
                "only single-task outputs merge; a multi-task evaluation is joined by its "
                "last call (--tasks splits it, see `python -m eval.robustness --help`)"
            )
    for key in same:
        values = {json.dumps(p.get(key)) for p in parts}
        if len(values) > 1:
            raise ValueError(f"the outputs differ in {key}: {', '.join(sorted(values))}")
    by_name: dict[str, dict] = {}
    for p in parts:
        for c in p["conditions"]:
            old = by_name.setdefault(c["name"], c)
            shared = set(old) & set(c)
            if any(json.dumps(old[k]) != json.dumps(c[k]) for k in shared):
                raise ValueError(f"condition {c['name']!r} is defined differently in the outputs")
    names = [n for n in order if n in by_name] if order is not None else list(by_name)
    runs: dict[tuple, dict] = {}
    for p in parts:
        for r in p["runs"]:
            key = (r.get("name"), r["run_dir"], r.get("checkpoint_step"))
            if key in runs:
                twice = sorted(set(runs[key]["results"]) & set(r["results"]))
                if twice:
                    raise ValueError(f"run {_where(r)} has condition(s) {twice} in two "
                                     "outputs; merge one of them")  # fmt: skip
                runs[key]["results"].update(r["results"])
            else:
                runs[key] = {**r, "results": dict(r["results"])}
    for r in runs.values():
        missing = [n for n in names if n not in r["results"]]
        if missing:
            raise ValueError(f"run {_where(r)} lacks condition(s) {missing}")
        r["results"] = {n: r["results"][n] for n in names}
    out_runs = list(runs.values())
    seen = [r.get("name") for r in out_runs]
    for r in out_runs:
        if r.get("name") is not None and seen.count(r["name"]) > 1:
            r["name"] = f"{r['name']}@{r.get('checkpoint_step')}"
    final = [r["name"] for r in out_runs if r.get("name") is not None]
    if len(set(final)) < len(final):
        raise ValueError("two merged runs share a name and a checkpoint step; rename one in "
                         "its results.json to tell them apart")  # fmt: skip
    return {**parts[0], "conditions": [by_name[n] for n in names], "runs": out_runs}


def save_video_grid(
    path: pathlib.Path, frames: np.ndarray, fps: float = 10.0, min_side: int = 96
) -> pathlib.Path:
    """A GIF grid of K episodes x C cameras (``viz.save_video_grid``), upscaled to
    at least ``min_side`` pixels so small renders stay legible."""
    return viz.save_video_grid(path, frames, fps, min_side=min_side)


# -- multi-task runs (DisDP Tables 1-3: rows = conditions, columns = tasks + average) ---


def _mean_over_tasks(cells: list[dict]) -> dict[str, Any]:
    """One condition's results averaged over tasks: per seed the mean over the tasks that
    have a value (None where none has), then mean and population std over seeds."""
    seeds = [[c["per_seed"][i] for c in cells] for i in range(len(cells[0]["per_seed"]))]
    metrics = [m for m in METRIC_INFO if any(m in c["mean"] for c in cells)]
    per_seed = []
    for row in seeds:
        out: dict[str, Any] = {"seed": row[0]["seed"]}
        for m in metrics:
            vals = [s[m] for s in row if s.get(m) is not None]
            out[m] = float(np.mean(vals)) if vals else None
        out["episodes"] = int(sum(s["episodes"] for s in row))
        per_seed.append(out)
    mean, std = {}, {}
    for m in metrics:
        vals = [s[m] for s in per_seed if s[m] is not None]
        mean[m] = float(np.mean(vals)) if vals else None
        std[m] = float(np.std(vals)) if vals else None
    return {"per_seed": per_seed, "mean": mean, "std": std}


def multitask_results(per_task: dict[str, dict]) -> dict[str, Any]:
    """``results.json`` of a multi-task evaluation from each task's ``results_dict``:
    settings, the tasks, the conditions, and per run every task's results and their mean
    over tasks (``"average"``, per seed then over seeds)."""
    tasks = list(per_task)
    first = per_task[tasks[0]]
    conditions = first["conditions"]
    out_runs = []
    for j, r in enumerate(first["runs"]):
        results = {t: per_task[t]["runs"][j]["results"] for t in tasks}
        average = {
            c["name"]: _mean_over_tasks([results[t][c["name"]] for t in tasks]) for c in conditions
        }
        keep = ("name", "run_dir", "experiment", "policy", "obs_mode", "checkpoint_step")
        out_runs.append({**{k: r[k] for k in keep}, "tasks": results, "average": average})
    return {
        "version": VERSION,
        "suite": first["suite"],
        "description": first["description"],
        "tasks": tasks,
        "episodes_per_seed": first["episodes_per_seed"],
        "seeds": first["seeds"],
        "split": first["split"],
        "steps": {t: per_task[t]["steps"] for t in tasks},
        "conditions": conditions,
        "runs": out_runs,
    }


def multitask_table(result: dict, run: dict, metric: str) -> list[str]:
    """One run's table: conditions as rows, one column per task and the average."""
    tasks = result["tasks"]
    lines = [f"### {run['name']}: {heading(metric)}", ""]
    lines.append("| Condition | " + " | ".join(tasks) + " | Average |")
    lines.append("| --- |" + " --- |" * (len(tasks) + 1))
    for cond in result["conditions"]:
        cells = [run["tasks"][t][cond["name"]] for t in tasks] + [run["average"][cond["name"]]]
        row = [_cell(c["mean"].get(metric), c["std"].get(metric)) for c in cells]
        lines.append(f"| {cond['label']} | " + " | ".join(row) + " |")
    return lines + [""]


def average_view(result: dict) -> dict:
    """A multi-task result seen as a single-task one whose runs' results are their
    averages over tasks, for the tables and plots that compare runs."""
    runs = [{"name": r["name"], "results": r["average"]} for r in result["runs"]]
    return {**result, "runs": runs}


def write_multitask(
    out_dir: pathlib.Path, result: dict, plots: bool = False
) -> dict[str, pathlib.Path]:
    """``results.json`` and ``table.md`` of a multi-task evaluation: first the runs side
    by side on the average over tasks (conditions x runs, best in bold: the layout of
    DisDP Tables 2 and 3), then per run and metric conditions x tasks + average; with
    ``plots``, ``success.png`` of the averages. Each task's own reports are in
    ``out_dir / task``."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"results": out_dir / "results.json", "table": out_dir / "table.md"}
    atomic_write_text(paths["results"], json.dumps(_json_safe(result), indent=2) + "\n")
    n, seeds = result["episodes_per_seed"], result["seeds"]
    lines = [
        f"# Robustness: {result['suite']} over {len(result['tasks'])} tasks",
        "",
        f"{result['description']}. {n} episodes x {len(seeds)} seeds ({seeds}, eval split) "
        "per task and condition; mean ± std over seeds, the average taken over tasks per "
        "seed. Each task's own tables are in its directory.",
        "",
        f"## The runs side by side, averaged over the {len(result['tasks'])} tasks",
        "",
    ]
    view = average_view(result)
    for metric in _metrics_present(view):
        lines += markdown_table(view, metric)
    lines += ["## Per run and task", ""]
    for run in result["runs"]:
        present = {m for cells in run["average"].values() for m in cells["mean"]}
        for metric in (m for m in METRIC_INFO if m in present):
            lines += multitask_table(result, run, metric)
    atomic_write_text(paths["table"], "\n".join(lines))
    if plots:
        paths["success"] = out_dir / "success.png"
        plot_bars(paths["success"], view, "success")
    return paths
