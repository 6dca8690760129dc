"""XLA:CPU settings that MJX needs on current jaxlib releases.

XLA:CPU's fusion emitters (the default since jaxlib 0.7) turn MJX's tree-walking
kernels (``mjx.kinematics``' per-depth ``scan`` over bodies) into very slow code:
on jaxlib 0.10.2, a 2-core x86 machine, the tabletop arm (14 bodies, a 10-deep
chain) takes 125 ms for ``mjx.kinematics`` of 4 envs with them and 0.6 ms without,
and one batched 20 Hz control step (25 physics steps) 4 s against 23 ms; the step
also compiles in 13 s instead of 24 s. The same regression is reported upstream as
"MJX ... >100x slower on jax>=0.7" (google-deepmind/mujoco#2957, jax-ml/jax#33761).
Push-T (shallow bodies) runs at the same speed either way and compiles ~30% faster.

``apply_cpu_defaults`` adds ``--xla_cpu_use_fusion_emitters=false`` to
``XLA_FLAGS``. XLA reads the variable when JAX creates its first backend, so it is
called when ``mjxrobust`` is imported (before any array exists); it changes nothing
when:

- ``XLA_FLAGS`` already names the flag (the user's choice wins);
- ``MJXROBUST_XLA_DEFAULTS=0`` is set;
- a GPU or TPU plugin for JAX is installed (the flag only touches XLA:CPU, and an
  accelerator host should not pay for a flag its jaxlib might not know: XLA aborts
  on unknown flags);
- the installed jaxlib is outside ``TESTED_JAXLIB`` (a release that may lack the
  flag).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os

FLAG = "--xla_cpu_use_fusion_emitters=false"
TESTED_JAXLIB = ((0, 10), (0, 11))  # [min, max) of (major, minor) known to have FLAG
_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "libtpu")


def _version(dist: str) -> tuple[int, ...] | None:
    try:
        text = importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None
    parts = []
    for piece in text.split(".")[:2]:
        digits = "".join(ch for ch in piece if ch.isdigit())
        parts.append(int(digits) if digits else 0)
    return tuple(parts)


def _has_accelerator_plugin() -> bool:
    if any(importlib.util.find_spec(name) is not None for name in _ACCELERATOR_PLUGINS):
        return True
    # jaxlib's namespace for PJRT plugins (jax_plugins.xla_cuda12, ...).
    return importlib.util.find_spec("jax_plugins") is not None


def cpu_defaults_apply(environ: dict[str, str] | None = None) -> bool:
    """Whether ``apply_cpu_defaults`` would add ``FLAG`` (module doc lists the cases)."""
    env = os.environ if environ is None else environ
    if env.get("MJXROBUST_XLA_DEFAULTS", "1") == "0":
        return False
    if "xla_cpu_use_fusion_emitters" in env.get("XLA_FLAGS", ""):
        return False
    version = _version("jaxlib")
    if version is None or not TESTED_JAXLIB[0] <= version < TESTED_JAXLIB[1]:
        return False
    return not _has_accelerator_plugin()


def apply_cpu_defaults(environ: dict[str, str] | None = None) -> bool:
    """Append ``FLAG`` to ``XLA_FLAGS`` where ``cpu_defaults_apply``; returns whether it did.

    Only effective before JAX's first computation in the process.
    """
    env = os.environ if environ is None else environ
    if not cpu_defaults_apply(env):
        return False
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {FLAG}".strip()
    return True
