"""Collect scripted-expert demonstrations in batch: ``python -m train.collect``.

Example::

    python -m train.collect --env pusht --episodes 200 --out data/pusht

Writes a demonstration store with ``summary.json``, ``report.md``, ``views.png`` and
``episode0.gif`` beside it (``lab.collect``).
"""

from __future__ import annotations

import json

import tyro

from lab import collect
from lab.collect import CollectConfig


def main() -> None:
    cfg = tyro.cli(CollectConfig)
    try:
        result = collect.collect(cfg)
    except ValueError as err:  # bad flags, paths or data: say what to change, no traceback
        raise SystemExit(f"error: {err}") from None
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
