"""Evaluation and benchmark launchers: python -m eval.robustness, eval.bench, ..."""

import mjxrobust  # noqa: F401  (first: its XLA defaults, and MJX imported quietly)
