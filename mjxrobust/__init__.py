"""mjxrobust: a JAX/MJX batch trainer and robustness lab for visuomotor policies."""

__version__ = "0.1.0"
