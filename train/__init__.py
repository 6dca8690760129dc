"""Training launchers: python -m train.imitation, train.rl, train.collect, train.campaign."""

import mjxrobust  # noqa: F401  (first: its XLA defaults, and MJX imported quietly)
