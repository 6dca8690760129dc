"""Off-policy RL: SAC and its representation-learning variants (MVDeepMDP paper, Sec. III-IV).

``SACConfig.objective`` picks the learner: "none" (SAC), "drq", "svea", "pad",
"deepmdp", "dbc" or "mvdeepmdp" (with ``fusion="poe"`` or ``"gpoe"``). Modules:

* ``config``: ``SACConfig``, ``default_config``, ``tiny_config``.
* ``networks``: per-modality Gaussian encoders, fusion, actor, twin critic, model heads.
* ``losses``: pure SAC and representation losses over arrays.
* ``replay``: the device ring buffer (``init_replay``, ``insert``, ``sample``).
* ``learner``: ``init``, ``update``, ``act``, PAD's ``init_pad_adaptation``/``pad_adapt``.
* ``train``: ``init_run_state``, ``make_train_step`` (for ``lax.scan``),
  ``make_train_chunk``, ``make_evaluate`` for any brax ``Env``.
"""

from mjxrobust.agents.rl.config import (
    FUSIONS,
    OBJECTIVES,
    SACConfig,
    default_config,
    tiny_config,
)
from mjxrobust.agents.rl.learner import (
    AgentSpec,
    TrainState,
    act,
    init,
    init_pad_adaptation,
    make_spec,
    pad_adapt,
    representation_loss,
    sample_modality_mask,
    update,
)
from mjxrobust.agents.rl.replay import ReplayBuffer, init_replay, insert, sample
from mjxrobust.agents.rl.train import (
    RunState,
    as_obs_dict,
    init_run_state,
    make_evaluate,
    make_train_chunk,
    make_train_step,
)

__all__ = [
    "FUSIONS",
    "OBJECTIVES",
    "AgentSpec",
    "ReplayBuffer",
    "RunState",
    "SACConfig",
    "TrainState",
    "act",
    "as_obs_dict",
    "default_config",
    "init",
    "init_pad_adaptation",
    "init_replay",
    "init_run_state",
    "insert",
    "make_evaluate",
    "make_spec",
    "make_train_chunk",
    "make_train_step",
    "pad_adapt",
    "representation_loss",
    "sample",
    "sample_modality_mask",
    "tiny_config",
    "update",
]
