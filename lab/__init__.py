"""The experiment layer under the launchers: run directories and config loading,
``load_policy(run_dir)``, the chunked host loop, suites, reports and model families.
``train`` and ``eval`` import it; it imports only ``envs`` and ``mjxrobust``."""

import mjxrobust  # noqa: F401  (first: its XLA defaults, and MJX imported quietly)


def __getattr__(name: str):
    # ``lab.load_policy`` without importing every learner with the package.
    if name == "load_policy":
        from lab.policy import load_policy

        return load_policy
    raise AttributeError(f"module 'lab' has no attribute {name!r}")
