"""LeRobot's Diffusion Policy trained on our demonstration stores, for the side by side
with our own trainer on the same demos (``python -m train.lerobot_dp``).

The model, its loss, noise scheduler, optimizer and learning-rate schedule are
LeRobot's own (``lerobot.policies.diffusion``, lerobot 0.4.4): ``DiffusionPolicy.forward``
gives the loss, ``DiffusionConfig.get_optimizer_preset`` / ``get_scheduler_preset`` the
Adam and cosine-with-warm-up schedule. Its Push-T recipe is the default: two observation
steps, a horizon of 16, 8 actions executed, 84 px random crops, a ResNet-18 with group
norm and 32 spatial-softmax keypoints per camera, a U-Net of 512-1024-2048 channels, DDPM
with 100 steps.

What LeRobot's dataset and processors do is done here, from the store's frames:

* windows as LeRobot's Push-T ``delta_timestamps`` give them: observations at t-1 and t
  (the first repeated at an episode's start), actions t-1 .. t+14, the steps past the
  episode's end copies of its last action, flagged ``action_is_pad`` (masked in the loss);
* normalisation as its Push-T mapping: cameras by per-channel mean and std in [0, 1],
  state and action min-max to [-1, 1], statistics over the store.

The store's cameras become LeRobot image features ``observation.images.<camera>``, its
``proprio`` ``observation.state``. The trained policy is saved with LeRobot's
``save_pretrained`` beside ``stats.json`` and ``train.json`` (samples/s), and
``DPModule`` runs it on our observation dicts for ``eval.lerobot_dp``'s factory.
Needs ``torch``, ``lerobot`` and ``diffusers`` (not in the base install).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from typing import Any

import numpy as np

from envs import registry
from mjxrobust.data import load_store

STATE_KEY = "observation.state"
ACTION_KEY = "action"


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


@dataclasses.dataclass(frozen=True)
class DPTrainConfig:
    """Training of LeRobot's Diffusion Policy on a demo store.

    Attributes:
      steps: optimizer steps.
      batch_size: windows per step (LeRobot's Push-T recipe: 64).
      seed: torch's seed (model init, batches, noise).
      device: torch device ("" picks cuda when there is one).
      n_obs_steps: observations per window (LeRobot's To).
      horizon: actions predicted per window, from the oldest observation on (H).
      n_action_steps: actions executed per policy call (Ta).
      crop: the random crop's (H, W) in training (centre crop in evaluation).
      down_dims: the U-Net's channels per stage.
      log_every: steps between the lines of ``train.json``'s loss log.
      max_minutes: stop after this wall time (0: no limit); the steps done are recorded.
    """

    steps: int = 1000
    batch_size: int = 64
    seed: int = 0
    device: str = ""
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    crop: tuple[int, int] = (84, 84)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    log_every: int = 100
    max_minutes: float = 0.0

    def __post_init__(self):
        for name in ("steps", "batch_size", "n_obs_steps", "horizon", "n_action_steps"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}"
                )
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            raise ValueError(
                f"--n-action-steps {self.n_action_steps} exceeds horizon - n_obs_steps + 1 = "
                f"{self.horizon - self.n_obs_steps + 1} (LeRobot's rule)"
            )


def window_indices(
    num_steps: int, n_obs: int, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window start t (0 .. T-1): observation steps [T, n_obs], action steps [T, H] and
    the action padding mask [T, H], as LeRobotDataset's delta timestamps clamp them
    (observations t - n_obs + 1 .. t; actions from the oldest observation on)."""
    t = np.arange(num_steps)[:, None]
    obs = np.clip(t + np.arange(-n_obs + 1, 1)[None], 0, num_steps - 1)
    raw = t + np.arange(-n_obs + 1, -n_obs + 1 + horizon)[None]
    return obs, np.clip(raw, 0, num_steps - 1), raw > num_steps - 1


def store_arrays(
    store_path: str | pathlib.Path,
) -> tuple[dict[str, np.ndarray], tuple[str, ...], str]:
    """The store's frames [E, T, C, H, W, 3] uint8, proprio [E, T, S] and actions [E, T, A],
    its env's camera names and the env's name. Raises ValueError for a store without frames."""
    store = load_store(store_path)
    obs = store.steps.get("obs", {})
    if "rgb" not in obs:
        raise ValueError(
            f"demo store {store_path} holds no camera frames (steps/obs/rgb): collect it with "
            "--frames (python -m train.collect ... --frames)"
        )
    cameras = tuple(registry.make(store.env_name).camera_names)
    arrays = {
        "rgb": np.asarray(obs["rgb"]),
        "proprio": np.asarray(obs["proprio"], np.float32),
        "action": np.asarray(store.steps["action"], np.float32),
    }
    if arrays["rgb"].shape[2] != len(cameras):
        raise ValueError(f"store frames have {arrays['rgb'].shape[2]} cameras, env {cameras}")
    return arrays, cameras, store.env_name


def fit_stats(
    arrays: dict[str, np.ndarray], cameras: tuple[str, ...]
) -> dict[str, dict[str, list]]:
    """LeRobot's Push-T normalisation statistics: per-camera channel mean/std of frames in
    [0, 1]; min/max of state and action."""
    stats: dict[str, dict[str, list]] = {}
    rgb = arrays["rgb"]
    for c, cam in enumerate(cameras):
        x = rgb[:, :, c].reshape(-1, 3).astype(np.float64) / 255.0
        stats[image_key(cam)] = {"mean": x.mean(0).tolist(), "std": x.std(0).tolist()}
    for key, name in ((STATE_KEY, "proprio"), (ACTION_KEY, "action")):
        x = arrays[name].reshape(-1, arrays[name].shape[-1])
        stats[key] = {"min": x.min(0).tolist(), "max": x.max(0).tolist()}
    return stats


def _minmax(x: Any, s: dict[str, list], torch: Any) -> Any:
    lo = torch.as_tensor(s["min"], dtype=torch.float32, device=x.device)
    hi = torch.as_tensor(s["max"], dtype=torch.float32, device=x.device)
    return 2.0 * (x - lo) / torch.clamp(hi - lo, min=1e-8) - 1.0


def _un_minmax(x: Any, s: dict[str, list], torch: Any) -> Any:
    lo = torch.as_tensor(s["min"], dtype=torch.float32, device=x.device)
    hi = torch.as_tensor(s["max"], dtype=torch.float32, device=x.device)
    return (x + 1.0) / 2.0 * (hi - lo) + lo


def _image(x: Any, s: dict[str, list], torch: Any) -> Any:
    """uint8 [..., H, W, 3] -> normalised float [..., 3, H, W]."""
    x = x.float().div(255.0).movedim(-1, -3)
    mean = torch.as_tensor(s["mean"], dtype=torch.float32, device=x.device)[:, None, None]
    std = torch.as_tensor(s["std"], dtype=torch.float32, device=x.device)[:, None, None]
    return (x - mean) / torch.clamp(std, min=1e-8)


def make_config(cfg: DPTrainConfig, cameras: tuple[str, ...], image_hw: tuple[int, int],
                state_dim: int, action_dim: int) -> Any:  # fmt: skip
    """LeRobot's ``DiffusionConfig`` for these features and ``cfg``."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    inputs = {image_key(c): PolicyFeature(FeatureType.VISUAL, (3, *image_hw)) for c in cameras}
    inputs[STATE_KEY] = PolicyFeature(FeatureType.STATE, (state_dim,))
    return DiffusionConfig(
        n_obs_steps=cfg.n_obs_steps,
        horizon=cfg.horizon,
        n_action_steps=cfg.n_action_steps,
        input_features=inputs,
        output_features={ACTION_KEY: PolicyFeature(FeatureType.ACTION, (action_dim,))},
        crop_shape=tuple(cfg.crop),
        down_dims=tuple(cfg.down_dims),
        device=cfg.device or None,
    )


def train(store_path: str | pathlib.Path, out: str | pathlib.Path, cfg: DPTrainConfig,
          progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Trains LeRobot's ``DiffusionPolicy`` on the store's demos; writes ``out/`` (the
    policy by ``save_pretrained``, ``stats.json``, ``train.json``) and returns the record."""
    import torch
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from tqdm import tqdm

    out = pathlib.Path(out)
    arrays, cameras, env_name = store_arrays(store_path)
    E, T = arrays["action"].shape[:2]
    device = cfg.device or ("cuda" if torch.cuda.is_available() else "cpu")
    cfg = dataclasses.replace(cfg, device=device)
    torch.manual_seed(cfg.seed)
    stats = fit_stats(arrays, cameras)
    config = make_config(cfg, cameras, arrays["rgb"].shape[3:5], arrays["proprio"].shape[-1],
                         arrays["action"].shape[-1])  # fmt: skip
    policy = DiffusionPolicy(config).to(device)
    policy.train()
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    scheduler = config.get_scheduler_preset().build(optimizer, cfg.steps)
    obs_t, act_t, pad = (torch.as_tensor(a, device=device)
                         for a in window_indices(T, cfg.n_obs_steps, cfg.horizon))  # fmt: skip
    # a store's arrays are read-only memory maps: torch gets a writable copy
    data = {
        k: torch.as_tensor(np.require(v, requirements="W"), device=device)
        for k, v in arrays.items()
    }
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
    log, t0, done = [], time.perf_counter(), 0
    t_first = None
    for step in tqdm(range(cfg.steps), desc="lerobot diffusion", disable=not progress):
        e = torch.randint(0, E, (cfg.batch_size,), generator=gen).to(device)
        t = torch.randint(0, T, (cfg.batch_size,), generator=gen).to(device)
        ot, at = obs_t[t], act_t[t]  # [B, To], [B, H]
        batch = {
            STATE_KEY: _minmax(data["proprio"][e[:, None], ot], stats[STATE_KEY], torch),
            ACTION_KEY: _minmax(data["action"][e[:, None], at], stats[ACTION_KEY], torch),
            "action_is_pad": pad[t],
        }
        for c, cam in enumerate(cameras):
            batch[image_key(cam)] = _image(
                data["rgb"][e[:, None], ot, c], stats[image_key(cam)], torch
            )
        loss, _ = policy.forward(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)  # LeRobot's default clip
        optimizer.step()
        scheduler.step()
        done = step + 1
        if step == 0:
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t_first = time.perf_counter()
        if done % cfg.log_every == 0 or done == cfg.steps:
            log.append({"step": done, "loss": float(loss.detach())})
        if cfg.max_minutes and time.perf_counter() - t0 > 60 * cfg.max_minutes:
            break
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    seconds = time.perf_counter() - (t_first or t0)
    record = {
        "env": env_name,
        "store": str(store_path),
        "cameras": list(cameras),
        "steps": done,
        "batch_size": cfg.batch_size,
        "samples": done * cfg.batch_size,
        "samples_per_s": (done - 1) * cfg.batch_size / seconds if done > 1 else float("nan"),
        "device": torch.cuda.get_device_name() if device.startswith("cuda") else device,
        "config": {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()
        },
        "loss": log,
    }
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    (out / "train.json").write_text(json.dumps(record, indent=1))
    return record


class DPModule:
    """A trained LeRobot Diffusion Policy as ``module(obs) -> actions`` on our observation
    dicts: ``rgb`` uint8 [B, To, C, H, W, 3] and ``proprio`` [B, To, S] in, actions
    [B, To - 1 + Ta, A] out in the env's units. LeRobot's chunk starts at the newest
    observation (``generate_actions``), so its front is padded with To - 1 copies of its
    first action, which the rollout never executes (``eval.outside``'s alignment)."""

    def __init__(self, path: str | pathlib.Path, device: str = "cpu"):
        import torch
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        path = pathlib.Path(path)
        if not (path / "stats.json").is_file():
            raise ValueError(
                f"{path} is no trained LeRobot diffusion policy (python -m train.lerobot_dp)"
            )
        self.torch = torch
        self.stats = json.loads((path / "stats.json").read_text())
        self.record = json.loads((path / "train.json").read_text())
        self.cameras = tuple(self.record["cameras"])
        self.policy = DiffusionPolicy.from_pretrained(path).to(device)
        self.policy.eval()
        self.config = self.policy.config

    def __call__(self, obs: dict[str, Any]) -> Any:
        torch = self.torch
        rgb = obs["rgb"]
        batch = {STATE_KEY: _minmax(obs["proprio"].float(), self.stats[STATE_KEY], torch)}
        images = [
            _image(rgb[:, :, c], self.stats[image_key(cam)], torch)
            for c, cam in enumerate(self.cameras)
        ]
        batch["observation.images"] = torch.stack(images, dim=-4)  # [B, To, C, 3, H, W]
        actions = self.policy.diffusion.generate_actions(batch)  # [B, Ta, A], newest obs on
        actions = _un_minmax(actions, self.stats[ACTION_KEY], torch)
        front = actions[:, :1].expand(-1, self.config.n_obs_steps - 1, -1)
        return torch.cat([front, actions], dim=1).float()
