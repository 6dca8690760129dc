"""``python -m eval.contract``: every registered env's observation and action contract
as JSON (``envs.contract``), with the presets that run on it and how many actions of
their chunks are executed before the next policy call.

    python -m eval.contract --env pusht insertion slide_block_to_target
    python -m eval.contract --out contract.json --markdown docs/contract.md
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
from typing import Any

import tyro

from envs import contract as contract_lib
from envs import registry
from lab import cli


@dataclasses.dataclass(frozen=True)
class ContractCli:
    """Env contracts.

    Attributes:
      env: registered envs (empty: all).
      out: write the JSON here instead of printing it.
      markdown: also write one table per env as Markdown here.
    """

    env: tuple[str, ...] = ()
    out: pathlib.Path | None = None
    markdown: pathlib.Path | None = None


def policy_side(env_name: str) -> dict[str, Any]:
    """The presets training on ``env_name``: their observation history ``To`` and the
    actions of a chunk executed per policy call ``Ta`` (1 for the RL agents)."""
    from lab.configs import imitation, rl

    out: dict[str, Any] = {}
    for name, make in sorted(imitation.PRESETS.items()):
        exp = make()
        if env_name in (exp.task_names if exp.data.tasks else (exp.data.env,)):
            p = exp.policy
            out[name] = {"obs_horizon": p.obs_horizon, "actions_per_call": p.action_horizon,
                         "predicted_actions": p.pred_horizon, "obs_mode": exp.obs_mode,
                         "action_mode": exp.action_mode}  # fmt: skip
    if env_name == "insertion":  # every RL preset trains on insertion (lab.rl.TASK)
        for name in sorted(rl.PRESETS):
            out[name] = {"obs_horizon": 1, "actions_per_call": 1, "predicted_actions": 1}
    return out


def markdown(contracts: list[dict[str, Any]]) -> str:
    """One table per env: key, shape, dtype, units, layout, range."""
    lines = []
    for c in contracts:
        lines += [f"### `{c['env']}` ({c['family']}, {c['control_hz']:g} Hz"
                  + (f", {c['episode_steps']} steps" if "episode_steps" in c else "") + ")",
                  "", "| key | shape | dtype | units | layout | range |",
                  "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        rows = [*c["observation"].items(), ("action", c["action"])]
        for key, f in rows:
            rng = "" if f.get("range") is None else f"{f['range'][0]} to {f['range'][1]}"
            layout = f.get("layout") or f.get("frame", "")
            lines.append(
                f"| {key} | {f['shape']} | {f['dtype']} | {f['units']} | {layout} | {rng} |"
            )
        lines += ["", f"Reset: {c['reset']}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    cfg = tyro.cli(ContractCli, args=argv)
    names = list(cfg.env) or registry.names()
    with cli.error_tail():
        contracts = []
        for name in names:
            c = contract_lib.contract(name)
            c["presets"] = policy_side(name)
            contracts.append(c)
    text = json.dumps(contracts, indent=2)
    if cfg.out is None:
        sys.stdout.write(text + "\n")
    else:
        cfg.out.parent.mkdir(parents=True, exist_ok=True)
        cfg.out.write_text(text + "\n")
    if cfg.markdown is not None:
        cfg.markdown.parent.mkdir(parents=True, exist_ok=True)
        cfg.markdown.write_text(markdown(contracts))


if __name__ == "__main__":
    main()
