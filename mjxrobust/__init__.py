"""mjxrobust: a JAX/MJX batch trainer and robustness lab for visuomotor policies."""

from mjxrobust import xla_flags as _xla_flags

# Before any JAX computation: XLA reads XLA_FLAGS when it creates the first backend.
_xla_flags.apply_cpu_defaults()

# What ``mujoco.mjx`` prints at import when the optional NVIDIA Warp backend is not
# installed; mjxrobust runs MJX's JAX backend, so it is no error.
WARP_ABSENT_LINES = (
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
)


def _import_mjx_quietly() -> None:
    """Imports ``mujoco.mjx`` without its two "Failed to import warp" lines when Warp is
    simply absent (any other output, e.g. a broken Warp install's error, is kept)."""
    import contextlib
    import io
    import sys

    if "mujoco.mjx.warp" in sys.modules:
        return
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            import mujoco.mjx.warp  # noqa: F401
    finally:
        kept = [line for line in out.getvalue().splitlines(keepends=True)
                if line.rstrip("\n") not in WARP_ABSENT_LINES]  # fmt: skip
        sys.stdout.write("".join(kept))


_import_mjx_quietly()

__version__ = "0.1.0"
