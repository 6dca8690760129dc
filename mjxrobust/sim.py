"""One control step of MJX physics whose derived quantities sit at the returned state.

``mjx.step`` runs ``mjx.forward`` and then integrates, so the data it returns carries
geom, site and camera poses, contacts and sensor readings of the state *before* the
last integration. An env that observes poses (proprioception, rendered frames) must
bring them up to date, and a separate ``mjx.kinematics`` pass after the substep loop
does that at a price: on XLA:CPU it compiles like a quarter of a whole ``mjx.step``
(the tabletop arm: 7 s of a 26 s step compile on a 2-core x86 machine, jaxlib 0.10.2),
once more for every jitted step of every env.

``advance`` instead runs the substep loop one iteration longer and skips the
integration in the last one: the final ``mjx.forward`` is compiled once with the loop
body and leaves everything it computes (kinematics, centres of mass, camera poses,
contacts, sensors) at the returned ``qpos``. The trajectory is that of plain
``mjx.step`` calls: ``mjx.forward`` writes neither ``qpos``, ``qvel``, ``time`` nor the
solver's warm start (only the integrators do), so the extra forward changes no later
step. It costs one forward pass per call at run time (1 / ``n_substeps`` more).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

_INTEGRATORS = {
    mjx.IntegratorType.EULER: mjx.euler,
    mjx.IntegratorType.RK4: mjx.rungekutta4,
    mjx.IntegratorType.IMPLICITFAST: mjx.implicit,
}


def integrator(model: mjx.Model):
    """The MJX integration function of ``model.opt.integrator`` (what ``mjx.step`` calls
    after ``mjx.forward``); a clear error for one MJX lacks."""
    kind = model.opt.integrator
    if kind not in _INTEGRATORS:
        names = ", ".join(k.name for k in _INTEGRATORS)
        raise ValueError(f"MJX integrates with {names}; the model asks for {kind!r}")
    return _INTEGRATORS[kind]


def advance(model: mjx.Model, data: mjx.Data, n_substeps: int) -> mjx.Data:
    """``n_substeps`` physics steps (``mjx.step``), then ``mjx.forward`` at the result.

    Same ``qpos``, ``qvel``, ``time`` and warm start as ``n_substeps`` calls of
    ``mjx.step``; every quantity ``mjx.forward`` computes is at the returned state
    (module doc). One ``lax.scan`` of ``n_substeps + 1`` iterations; the integration is
    a ``lax.cond`` on the (unbatched) iteration index, so it stays a branch under
    ``vmap``.
    """
    if n_substeps < 1:
        raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
    integrate = integrator(model)

    def body(d: mjx.Data, i: jax.Array) -> tuple[mjx.Data, None]:
        d = mjx.forward(model, d)
        d = jax.lax.cond(i < n_substeps, lambda x: integrate(model, x), lambda x: x, d)
        return d, None

    data, _ = jax.lax.scan(body, data, jnp.arange(n_substeps + 1))
    return data
