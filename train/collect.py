"""Collect scripted-expert demonstrations in batch: ``python -m train.collect``.

Example::

    python -m train.collect --env pusht --episodes 200 --out data/pusht

Writes a demonstration store with ``summary.json``, ``report.md``, ``views.png`` and
``episode0.gif`` beside it (``lab.collect``).
"""

from __future__ import annotations

import json

import tyro

from lab import cli, collect
from lab.collect import CollectConfig


def main() -> None:
    cfg = tyro.cli(CollectConfig)
    with cli.error_tail():
        result = collect.collect(cfg)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
