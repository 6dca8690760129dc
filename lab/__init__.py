"""The experiment layer under the launchers: run directories and config loading,
``load_policy(run_dir)``, the chunked host loop, suites, reports and model families.
``train`` and ``eval`` import it; it imports only ``envs`` and ``mjxrobust``."""

import mjxrobust  # noqa: F401  (first: its XLA defaults, and MJX imported quietly)
