"""Train an imitation policy on expert demonstrations: ``python -m train.imitation PRESET``.

Examples::

    python -m train.imitation smoke
    python -m train.imitation pusht-beso-image --train.steps 20000
    python -m train.imitation pusht-dp-unet-hybrid --run-dir runs/dp1
    python -m train.imitation colosseum-disdp    # one policy over the tabletop tasks

The run directory holds ``config.json``, ``metrics.jsonl``, TensorBoard events,
orbax checkpoints, ``eval.json`` and ``report.md``; re-running the same command
resumes it (``lab.imitation`` says how the run is trained and evaluated).
"""

from __future__ import annotations

import json

import tyro

from lab import cli, imitation
from lab.configs.imitation import PRESETS


def main() -> None:
    cfg = tyro.extras.overridable_config_cli(
        {name: (fn.__doc__ or name, fn()) for name, fn in PRESETS.items()}
    )

    def resume():  # where Ctrl-C leaves the run
        return cfg.seed_runs()[0].resolved_run_dir, "step"

    with cli.error_tail(FloatingPointError, resume=resume):
        result = imitation.train(cfg)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
