"""mjxrobust: a JAX/MJX batch trainer and robustness lab for visuomotor policies."""

from mjxrobust import xla_flags as _xla_flags

# Before any JAX computation: XLA reads XLA_FLAGS when it creates the first backend.
_xla_flags.apply_cpu_defaults()

__version__ = "0.1.0"
