"""RLBench's task variations: which variation an episode is, kept in ``qpos``.

An RLBench task has ``variation_count()`` variations and ``init_episode(index)``
returns the variation's instruction paraphrases (James et al., RA-L 2020): open
drawer's bottom, middle and top drawer, meat on grill's chicken and steak, reach
and drag's 20 target colours. Here a task with variations declares
``num_variations`` and a ``variation`` field (-1: drawn per episode from the layout
key; 0..n-1: fixed, for collecting demonstrations of one variation) and keeps the
episode's index as one more coordinate of its ``q``: a slide joint on a body
without geoms that nothing pushes (its axis is normal to gravity and it touches
nothing), so the index stays exact through the episode, a stored state carries it,
and success, the expert and re-rendering read it from ``qpos`` alone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

VARIATION_JOINT = "task_variation"  # body and slide joint holding the episode's index


def body_xml() -> str:
    """The body whose slide joint holds the variation index (no geoms, no contacts)."""
    return f"""
<body name="{VARIATION_JOINT}" pos="0 0 -0.5">
  <joint name="{VARIATION_JOINT}" type="slide" axis="1 0 0" limited="false" damping="1"/>
  <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
</body>"""


def check(variation: int, count: int, task: str) -> None:
    """ValueError unless ``variation`` is -1 (per episode) or one of ``count``."""
    if int(variation) != variation or not -1 <= variation < count:
        raise ValueError(
            f"{task}: variation must be -1 (drawn per episode) or in 0..{count - 1}, "
            f"got {variation}"
        )


def choose(key: jax.Array, variation: int, count: int) -> jax.Array:
    """The episode's variation index [] float32 (a ``q`` coordinate): ``variation`` when
    fixed (>= 0), else ~ U{0, .., count - 1} from ``key``."""
    if variation >= 0:
        return jnp.float32(variation)
    return jax.random.randint(key, (), 0, count).astype(jnp.float32)


def index(value: jax.Array) -> jax.Array:
    """The variation index [] int32 from its ``q`` coordinate."""
    return jnp.round(value).astype(jnp.int32)
