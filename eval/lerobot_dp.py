"""LeRobot's Diffusion Policy, trained by ``python -m train.lerobot_dp``, as an outside
policy for the suites::

    MJXROBUST_LEROBOT_DP=runs/lerobot-dp python -m eval.robustness \
        --policy eval.lerobot_dp:make_policy --env pusht --suite pusht-ood --out reports/dp

The factory reads the trained policy's directory from ``MJXROBUST_LEROBOT_DP`` (a
factory is called with the env's contract only, ``eval.outside``), checks that the
contract's cameras and state are the ones it was trained on, and returns it as a
``TorchPolicy`` (``lab.lerobot_dp.DPModule``): To = 2 observations in, LeRobot's 8
executed actions out, its chunk padded in front to the rollout's alignment.
"""

from __future__ import annotations

import os

from eval.outside import PolicyRequest, TorchPolicy
from lab import lerobot_dp

ENV_VAR = "MJXROBUST_LEROBOT_DP"


def make_policy(request: PolicyRequest) -> TorchPolicy:
    """The trained LeRobot Diffusion Policy in ``$MJXROBUST_LEROBOT_DP`` for ``request``.

    Raises:
      ValueError: the variable is unset, or the env's observations are not the ones the
        policy was trained on (cameras, image size, state size).
    """
    path = os.environ.get(ENV_VAR, "")
    if not path:
        raise ValueError(f"set {ENV_VAR} to the directory python -m train.lerobot_dp wrote")
    module = lerobot_dp.DPModule(path, device=request.device)
    obs = request.contract["observation"]
    if "rgb" not in obs or "proprio" not in obs:
        raise ValueError(
            f"{path}: needs 'rgb' and 'proprio' observations; the env gives {sorted(obs)}"
        )
    rgb, state = obs["rgb"]["shape"], obs["proprio"]["shape"]
    feats = module.config.input_features
    want_hw = tuple(feats[lerobot_dp.image_key(module.cameras[0])].shape[1:])
    want_state = tuple(feats[lerobot_dp.STATE_KEY].shape)
    if rgb[0] != len(module.cameras) or tuple(rgb[1:3]) != want_hw or tuple(state) != want_state:
        raise ValueError(
            f"{path} was trained on {len(module.cameras)} cameras {module.cameras} of {want_hw} px "
            f"and state {want_state}; the env gives rgb {tuple(rgb)} and proprio {tuple(state)}"
        )
    cfg = module.config
    return TorchPolicy(
        module,
        obs_horizon=cfg.n_obs_steps,
        pred_horizon=cfg.n_obs_steps - 1 + cfg.n_action_steps,
        action_horizon=cfg.n_action_steps,
        name="lerobot-diffusion",
    )
