"""Train a SAC-family agent on PCB insertion: ``python -m train.rl PRESET``.

Examples::

    python -m train.rl rl-smoke
    python -m train.rl insertion-mvdeepmdp-gpoe --train.max-minutes 20
    python -m train.rl insertion-sac --seed 1 --run-dir runs/sac-s1

The run directory holds ``config.json``, ``metrics.jsonl``, TensorBoard events,
orbax checkpoints of the whole run state, ``eval.json`` and ``report.md``;
re-running the same command resumes it (``lab.rl`` says how).
"""

from __future__ import annotations

import json

import tyro

from lab import cli, rl
from lab.configs.rl import PRESETS


def main() -> None:
    cfg = tyro.extras.overridable_config_cli(
        {name: (fn.__doc__ or name, fn()) for name, fn in PRESETS.items()}
    )

    def resume():  # where Ctrl-C leaves the run
        return cfg.seed_runs()[0].resolved_run_dir, "env step"

    with cli.error_tail(FloatingPointError, resume=resume):
        result = rl.train(cfg)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
