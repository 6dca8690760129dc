"""Result files of measurement sweeps (``eval.bench`` and its sub-commands)."""

from __future__ import annotations

import json
import pathlib
from typing import Any


def record(out: pathlib.Path, results: dict[str, Any], run: dict[str, Any]) -> None:
    """Adds a measurement to ``results["runs"]``, prints it and rewrites ``out``, so an
    interrupted sweep keeps what it measured."""
    print(json.dumps(run), flush=True)
    results["runs"].append(run)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
