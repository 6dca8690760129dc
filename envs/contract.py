"""What an env gives a policy and takes from it, as data: the observation and action
contract that a policy trained elsewhere must meet to run on our batched suites.

``contract(name)`` builds the registered env, traces one reset abstractly
(``jax.eval_shape``, nothing is simulated) for the observation keys' shapes and
dtypes, and joins them to each family's stated units, frames, layouts and ranges
(``FIELDS``, which restate the env modules' docstrings). The policy side (how many
actions of a chunk are executed before the next call) belongs to a preset, not to an
env: ``eval.contract`` adds it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

from envs import registry

_RGB = {
    "units": "8-bit colour",
    "layout": "[cameras, height, width, 3] channels-last, cameras in the order of 'cameras'",
    "range": [0, 255],
}

# Per family: every observation key and the action, as the env modules document them.
FIELDS: dict[str, dict[str, Any]] = {
    "pusht": {
        "observation": {
            "rgb": _RGB,
            "proprio": {
                "units": "metres (1 px of the benchmark = 1 mm), table frame, goal T at "
                "(0, 0, pi/4)",
                "layout": "tool tip (x, y); with obs_mode='state' also the block's "
                "(x, y, cos yaw, sin yaw)",
                "range": [-0.256, 0.256],
            },
            # interface="gym-pusht": gym-pusht's obs_type="pixels_agent_pos".
            "pixels": {
                "units": "8-bit colour",
                "layout": "[height, width, 3] channels-last: gym-pusht's frame",
                "range": [0, 255],
            },
            "agent_pos": {
                "units": "pixels of gym-pusht's 512 x 512 frame, y down the image",
                "layout": "tool tip (x, y)",
                "range": [0, 512],
            },
        },
        "action": {
            "units": "metres",
            "frame": "table frame; action_mode='absolute': the tip's (x, y) position "
            "target (the benchmark's); 'delta': its offset from the tip",
            "range": [-0.256, 0.256],
        },
        "reset": "block xy ~ U(-block_range, block_range)^2, yaw ~ U(-pi, pi), redrawn "
        "while too near the goal; tip xy ~ U(-tool_range, tool_range)^2 clear of the block; "
        "the goal T fixed at (0, 0, pi/4)",
    },
    "tabletop": {
        "observation": {
            "rgb": _RGB,
            "proprio": {
                "units": "metres and a unit quaternion",
                "layout": "TCP position (x, y, z, world frame), orientation quaternion "
                "(w, x, y, z; w >= 0), opening between the fingers",
                "range": None,
            },
            "joints": {
                "units": "radians and metres",
                "layout": "7 arm joint angles, then 2 finger positions",
                "range": None,
            },
        },
        "action": {
            "units": "(dx, dy, dz) x 1 cm, (droll, dpitch, dyaw) x 3 deg, gripper",
            "frame": "end-effector delta in the world frame from the measured TCP pose; "
            "gripper -1 closed, +1 open",
            "range": [-1.0, 1.0],
        },
        "reset": "the task's objects placed by its layout sampler, the arm at its home "
        "pose, the episode's render variation drawn",
    },
    "insertion": {
        "observation": {
            "rgb": _RGB,
            "proprio": {
                "units": "metres and radians",
                "layout": "TCP pose (x, y, z, roll, pitch, yaw) relative to the estimated "
                "insertion pose (off the true one by the episode's estimation error)",
                "range": None,
            },
            "twist": {
                "units": "m/s and rad/s",
                "layout": "TCP velocity (vx, vy, vz, wx, wy, wz), workspace frame",
                "range": None,
            },
            "force": {
                "units": "N and N m",
                "layout": "wrench on the tool (Fx, Fy, Fz, Tx, Ty, Tz), sensor frame; "
                "pressing down reads Fz > 0",
                "range": None,
            },
        },
        "action": {
            "units": "(dx, dy, dz) x 2 mm, dyaw x 1 deg",
            "frame": "moves the compliant tool's target pose, workspace frame; the yaw "
            "target is clipped to +-45 deg",
            "range": [-1.0, 1.0],
        },
        "reset": "TCP xy ~ U(-5, 5)^2 mm and yaw ~ U(-15, 15) deg around the site, lead "
        "tips start_height above the board; the pose estimation error drawn",
    },
}


def family(env: Any) -> str:
    """The env's family: the package under ``envs`` that defines its class."""
    parts = type(env).__module__.split(".")
    if len(parts) < 2 or parts[0] != "envs" or parts[1] not in FIELDS:
        raise ValueError(f"no contract for env class {type(env).__qualname__}")
    return parts[1]


# The action of an env whose config sets ``interface`` to a key here, in place of its
# family's (Push-T's interface="gym-pusht": gym-pusht's own action).
ACTION_BY_INTERFACE: dict[str, dict[str, Any]] = {
    "gym-pusht": {
        "units": "pixels of gym-pusht's 512 x 512 frame, y down the image",
        "frame": "the tip's absolute (x, y) position target in gym-pusht's frame",
        "range": [0, 512],
    },
}


def contract(name: str, **overrides: Any) -> dict[str, Any]:
    """The observation and action contract of registered env ``name`` (its config
    fields overridden by keyword, e.g. ``height=96``), as JSON-ready data."""
    env = registry.make(name, **overrides)
    fam = family(env)
    fields = FIELDS[fam]
    state = jax.eval_shape(env.reset, jax.random.key(0))
    observation = {}
    for key, leaf in sorted(state.obs.items()):
        if key not in fields["observation"]:
            raise ValueError(f"{name}: observation {key!r} has no stated contract in FIELDS")
        observation[key] = {
            "shape": list(leaf.shape),
            "dtype": str(leaf.dtype),
            **fields["observation"][key],
        }
    config = env.config
    action = ACTION_BY_INTERFACE.get(getattr(config, "interface", None), fields["action"])
    dt = float(config.control_dt)
    out = {
        "env": name,
        "family": fam,
        "cameras": list(env.camera_names) if "rgb" in observation else [],
        "control_hz": round(1.0 / dt, 6),
        "observation": observation,
        "action": {"shape": [env.action_size], "dtype": "float32", **action},
        "reset": fields["reset"],
        "config": {k: _jsonable(v) for k, v in dataclasses.asdict(config).items()},
    }
    steps = getattr(config, "episode_steps", None)
    if steps is not None:
        out["episode_steps"] = int(steps)
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_jsonable(x) for x in v]
    if isinstance(v, bool | int | float | str) or v is None:
        return v
    return str(v)
