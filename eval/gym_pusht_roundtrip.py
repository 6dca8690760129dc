"""One image policy in gym-pusht and in our env with its look, over the same episodes.

    python -m eval.gym_pusht_roundtrip --episodes 100 --out roundtrip.json
    python -m eval.gym_pusht_roundtrip --run-dir runs/RUN --episodes 100

The policy sees gym-pusht's ``pixels_agent_pos`` observation (a 96 x 96 frame and the
agent's position in pixels) and returns gym-pusht's action (an absolute target in
pixels). It runs twice over the same initial states, read off gym-pusht's own
``reset(seed=seed + i)``:

* in gym-pusht itself (pymunk, frames drawn by pygame), one episode after another, one
  policy call per step, as its users evaluate;
* in our env with ``look="gym-pusht"`` and ``interface="gym-pusht"`` (our JAX mechanics
  and rasteriser), all episodes at once in one jitted rollout.

Both run the 300 steps of an episode (gym-pusht's ``terminated`` is read but does not
stop it), and report gym-pusht's success (coverage > 0.95 at some step), ours (the
block within 2 cm and 10 deg of the goal at the end), the mean maximum coverage and
episodes per second. Episode ``i`` is the same start in both, so the two successes
are compared as paired outcomes: the episodes that succeed in one and not the other.

Two policies, each the same jitted function in both loops:

* ``--run-dir RUN``: an imitation run of ``python -m train.imitation`` trained on the
  ``pusht-gym-look`` task (frames drawn as gym-pusht draws them, one camera),
  wrapped to gym-pusht's interface: ``pixels`` is its camera, ``agent_pos`` (pixels)
  its TCP, its action chunks are executed Ta steps at a time and turned into pixel
  targets;
* without it, ``perception-expert``, an image policy needing no training: it reads
  the block's pose off the frame (the slate-grey pixels' centroid, principal axis and
  skew: the T's stem is its long, thin side) and hands it, with ``agent_pos``, to the
  scripted expert (``envs.pusht.expert``). Its actions depend on the pixels only
  through that estimate, so a frame drawn differently moves its actions.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from envs.pusht import expert as expert_lib
from envs.pusht import geometry, look
from envs.pusht.env import GOAL_POSE, PushT, PushTConfig
from mjxrobust.metrics import COVERAGE_SUCCESS
from mjxrobust.policy_rollout import ChunkSpec

# Palette of gym-pusht's frame (the walls' grey left out: they lie on the border,
# which is not read, and a white-slate blend is nearer grey than either).
PALETTE = np.array(
    [look.WHITE, look.LIGHT_GREEN, look.SLATE, look.SLATE_LIGHT, look.ROYAL_BLUE,
     look.ROYAL_BLUE_LIGHT],
    np.float32,
)  # fmt: skip
BLOCK_COLOURS = (2, 3)  # PALETTE rows of the block
BORDER = 2  # output pixels along each edge not read (the walls)


@dataclasses.dataclass(frozen=True)
class RoundTripConfig:
    """The round trip.

    Attributes:
      run_dir: an imitation run trained on ``pusht-gym-look`` to evaluate; none: the
        perception expert.
      episodes: episodes in each simulator (the same initial states).
      steps: steps per episode (gym-pusht's 300).
      seed: episode ``i`` starts from gym-pusht's ``reset(seed=seed + i)``.
      size: frame height and width (gym-pusht's 96); a run's own image size wins.
      out: write the results here as JSON (none when unset).
    """

    run_dir: pathlib.Path | None = None
    episodes: int = 100
    steps: int = 300
    seed: int = 100_000
    size: int = 96
    out: pathlib.Path | None = None


def _palette_blends() -> tuple[np.ndarray, np.ndarray]:
    """The palette and the even blends of its pairs [K, 3], with each one's block weight
    [K] (1 for a block colour, 0.5 for a blend of one with another colour)."""
    block = np.isin(np.arange(len(PALETTE)), BLOCK_COLOURS).astype(np.float32)
    colours, weights = list(PALETTE), list(block)
    for i in range(len(PALETTE)):
        for j in range(i + 1, len(PALETTE)):
            colours.append((PALETTE[i] + PALETTE[j]) / 2)
            weights.append((block[i] + block[j]) / 2)
    return np.asarray(colours, np.float32), np.asarray(weights, np.float32)


def pose_from_pixels(pixels: jax.Array) -> jax.Array:
    """The block's pose (x, y, yaw) [3] in metres read off a gym-pusht frame [H, W, 3].

    Each pixel is matched to the nearest of the palette's colours and their even
    blends (the resize blends neighbours): a block colour weighs 1, a blend of a block
    colour with another 0.5. The weighted centroid is the T's area centroid, the major
    principal axis its stem's axis, oriented by the third moment (the stem reaches
    79 mm past the centroid, the bar 41 mm).
    """
    h, w = pixels.shape[:2]
    rgb = pixels.astype(jnp.float32)
    colours, weights = _palette_blends()
    d2 = jnp.sum((rgb[..., None, :] - jnp.asarray(colours)) ** 2, -1)
    mask = jnp.asarray(weights)[jnp.argmin(d2, -1)]
    rows, cols = np.arange(h), np.arange(w)
    inner = ((rows >= BORDER) & (rows < h - BORDER))[:, None] & (
        (cols >= BORDER) & (cols < w - BORDER)
    )[None]
    m = mask * jnp.asarray(inner, jnp.float32)
    # Output pixel (i, j) samples gym-pusht's 512-px canvas at ((j + .5) 512 / w - .5, ..).
    px = (np.arange(w) + 0.5) * look.WINDOW / w - 0.5
    py = (np.arange(h) + 0.5) * look.WINDOW / h - 0.5
    pts = jnp.stack(jnp.meshgrid(jnp.asarray(px), jnp.asarray(py), indexing="xy"), -1)
    pts = look.from_pixels(pts)  # [h, w, 2] metres
    # Stray matches (the agent's rim blended with its centre can pass for a blend of
    # the block's) would pull the third moment: drop pixels beyond the T's reach from a
    # first centroid (its farthest point is 79 mm from its centroid), then measure.
    c = jnp.sum(pts * m[..., None], (0, 1)) / jnp.maximum(m.sum(), 1.0)
    for reach in (2 * geometry.RADIUS, geometry.RADIUS + 0.008):
        m = m * (jnp.linalg.norm(pts - c, axis=-1) <= reach)
        c = jnp.sum(pts * m[..., None], (0, 1)) / jnp.maximum(m.sum(), 1.0)
    n = jnp.maximum(m.sum(), 1.0)
    d = (pts - c) * jnp.sqrt(m)[..., None]
    cov = jnp.einsum("hwi,hwj->ij", d, d) / n
    _, vecs = jnp.linalg.eigh(cov)
    axis = vecs[:, 1]  # major axis: the stem's
    proj = jnp.sum((pts - c) * axis, -1)
    skew = jnp.sum(m * proj**3)
    axis = jnp.where(skew >= 0, axis, -axis)  # the T frame's +y
    yaw = jnp.arctan2(-axis[0], axis[1])
    origin = c - geometry.rot2(yaw) @ jnp.asarray(geometry.CENTROID)
    return jnp.concatenate([origin, yaw[None]])


@dataclasses.dataclass(frozen=True)
class GymPolicy:
    """A batched policy on gym-pusht's interface, with a carry between steps.

    Attributes:
      name: a label for reports.
      init: ``(pixels [B, H, W, 3] uint8, agent_pos [B, 2] px) -> carry`` at an
        episode's first observation (all B episodes start together).
      act: ``(carry, pixels, agent_pos, key) -> (carry, target [B, 2] px)`` once per
        step, the first call on the observation ``init`` saw.
      size: the frame size it needs (a trained run's image size); None: any.
    """

    name: str
    init: Callable
    act: Callable
    size: int | None = None


def perception_expert(cfg: expert_lib.ExpertConfig | None = None) -> GymPolicy:
    """The scripted expert acting on the block pose read off the frame (no carry)."""
    cfg = cfg or expert_lib.ExpertConfig()
    goal = jnp.asarray(GOAL_POSE, jnp.float32)

    def one(pixels, agent_pos):
        block = pose_from_pixels(pixels)
        tool = look.from_pixels(agent_pos.astype(jnp.float32))
        return look.to_pixels(expert_lib.expert_target(block, tool, goal, cfg))

    def act(carry, pixels, agent_pos, key):
        del key
        return carry, jax.vmap(one)(pixels, agent_pos)

    return GymPolicy("perception-expert", lambda pixels, agent_pos: (), act)


def run_policy(run_dir: pathlib.Path) -> GymPolicy:
    """An imitation run trained on ``pusht-gym-look``, on gym-pusht's interface
    (``chunk_policy`` of its ``act_fn``)."""
    from lab import imitation, runs

    run = runs.load_run(run_dir)
    cfg, p = run.config, run.policy
    if cfg.data.env != "pusht-gym-look" or cfg.multitask:
        raise ValueError(
            f"--run-dir {run_dir} was trained on {list(cfg.task_names)}; the round trip "
            "needs a single-task run on pusht-gym-look (frames drawn as gym-pusht draws them)"
        )
    act_fn = imitation.make_act_fn(p, run.params, run.normalizers, cfg.obs_mode)
    spec = ChunkSpec(p.obs_horizon, p.pred_horizon, p.action_horizon)
    return chunk_policy(
        act_fn, spec, p.action_dim, cfg.obs_mode, cfg.action_mode,
        name=f"{run.name} (step {run.step})", size=p.image_size,
    )  # fmt: skip


def chunk_policy(
    act_fn: Callable, spec: ChunkSpec, action_dim: int, obs_mode: str, action_mode: str,
    name: str, size: int | None = None,
) -> GymPolicy:  # fmt: skip
    """Our chunk policy ``act_fn(history, key) -> actions [H, Da]`` (one env, our units)
    on gym-pusht's interface: ``pixels`` is its one camera, ``agent_pos`` its TCP in
    metres; every Ta steps it predicts a chunk from the last To observations and the
    steps execute ``actions[To-1 : To-1+Ta]`` (``mjxrobust.policy_rollout``'s schedule),
    each turned into a pixel target (a delta from the tool's position at that step, or
    an absolute target, as the run acts)."""
    first, ta = spec.first_action, spec.action_horizon

    def observe(pixels, agent_pos):
        obs = {"rgb": pixels[:, None]}
        if obs_mode != "image":
            obs["proprio"] = look.from_pixels(agent_pos.astype(jnp.float32))
        return obs

    def init(pixels, agent_pos):
        obs = observe(pixels, agent_pos)
        history = jax.tree.map(lambda x: jnp.repeat(x[:, None], spec.obs_horizon, 1), obs)
        chunk = jnp.zeros((pixels.shape[0], spec.pred_horizon, action_dim), jnp.float32)
        return history, chunk, jnp.zeros((), jnp.int32)

    def act(carry, pixels, agent_pos, key):
        history, chunk, t = carry
        obs = observe(pixels, agent_pos)
        pushed = jax.tree.map(lambda h, x: jnp.concatenate([h[:, 1:], x[:, None]], 1), history, obs)
        history = jax.tree.map(lambda a, b: jnp.where(t > 0, a, b), pushed, history)
        keys = jax.random.split(key, pixels.shape[0])
        chunk = jax.lax.cond(
            t % ta == 0, lambda: jax.vmap(act_fn)(history, keys).astype(jnp.float32),
            lambda: chunk,
        )  # fmt: skip
        action = chunk[:, first + t % ta]
        if action_mode == "delta":
            action = look.from_pixels(agent_pos.astype(jnp.float32)) + action
        return (history, chunk, t + 1), look.to_pixels(action)

    return GymPolicy(name, init, act, size=size)


def gym_pusht_initial_states(episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Block poses [E, 3] and agent positions [E, 2] (our frame, m) of gym-pusht's
    ``reset(seed=seed + i)``, read off its bodies after the reset."""
    import gym_pusht  # noqa: F401  (registers the env; in the test extra)
    import gymnasium as gym

    env = gym.make("gym_pusht/PushT-v0", obs_type="pixels_agent_pos").unwrapped
    blocks, tools = [], []
    for i in range(episodes):
        env.reset(seed=seed + i)
        blocks.append([*look.from_pixels(np.asarray(env.block.position)), env.block.angle])
        tools.append(look.from_pixels(np.asarray(env.agent.position)))
    return np.asarray(blocks, np.float32), np.asarray(tools, np.float32)


def _summary(cov95: np.ndarray, tol: np.ndarray, max_cov: np.ndarray, seconds: float) -> dict:
    e = len(cov95)
    return {
        "success_cov95": float(np.mean(cov95)),
        "success_2cm_10deg": float(np.mean(tol)),
        "max_coverage": float(np.mean(max_cov)),
        "seconds": seconds,
        "episodes_per_s": e / seconds,
        "per_episode": {
            "success_cov95": cov95.astype(int).tolist(),
            "success_2cm_10deg": tol.astype(int).tolist(),
            "max_coverage": np.round(max_cov, 4).tolist(),
        },
    }


def run_gym_pusht(policy: GymPolicy, cfg: RoundTripConfig, progress: bool = True) -> dict:
    """The policy in gym-pusht's own loop: its reset, its frames, its step."""
    import gym_pusht  # noqa: F401
    import gymnasium as gym
    from tqdm import tqdm

    env = gym.make(
        "gym_pusht/PushT-v0", obs_type="pixels_agent_pos",
        observation_width=cfg.size, observation_height=cfg.size,
    ).unwrapped  # fmt: skip
    ours = PushT(PushTConfig(render=False, obs_mode="state"))  # the 2 cm / 10 deg rule
    init = jax.jit(lambda p, a: policy.init(p[None], a[None]))

    @jax.jit
    def act_one(carry, p, a, key):
        carry, action = policy.act(carry, p[None], a[None], key)
        return carry, action[0]

    blank = (jnp.zeros((cfg.size, cfg.size, 3), jnp.uint8), jnp.zeros(2, jnp.float32))
    jax.block_until_ready(act_one(init(*blank), *blank, jax.random.key(0)))  # compile
    cov95, tol, max_cov = [], [], []
    t0 = time.perf_counter()
    for i in tqdm(range(cfg.episodes), desc="gym-pusht", unit="episode", disable=not progress):
        obs, _ = env.reset(seed=cfg.seed + i)
        pixels, agent_pos = obs["pixels"], obs["agent_pos"].astype(np.float32)
        carry, key = init(pixels, agent_pos), jax.random.key(cfg.seed + i)
        peak = 0.0
        for t in range(cfg.steps):
            carry, action = act_one(carry, pixels, agent_pos, jax.random.fold_in(key, t))
            if not np.all(np.isfinite(action)):
                raise ValueError(f"{policy.name} returned {action} in episode {i}, step {t}")
            obs, _, _, _, info = env.step(np.asarray(action, np.float64))
            pixels, agent_pos = obs["pixels"], obs["agent_pos"].astype(np.float32)
            peak = max(peak, info["coverage"])
        block = np.array([*look.from_pixels(np.asarray(env.block.position)), env.block.angle])
        err = float(ours.normalised_error(jnp.asarray(block), ours.goal_pose))
        cov95.append(peak > COVERAGE_SUCCESS)
        tol.append(err < 1.0)
        max_cov.append(peak)
    seconds = time.perf_counter() - t0
    return _summary(np.asarray(cov95), np.asarray(tol), np.asarray(max_cov), seconds)


def run_ours(
    policy: GymPolicy, cfg: RoundTripConfig, blocks: np.ndarray, tools: np.ndarray
) -> dict:
    """The policy in our env with gym-pusht's look and interface, every episode at once
    in one jitted rollout from the given initial states."""
    env = PushT(
        PushTConfig(
            look="gym-pusht", interface="gym-pusht", height=cfg.size, width=cfg.size,
            obs_mode="image",
        )
    )  # fmt: skip

    def rollout(blocks, tools):
        keys = jax.random.split(jax.random.key(0), blocks.shape[0])
        state = jax.vmap(env.reset_to_state)(keys, blocks, tools)
        carry = policy.init(state.obs["pixels"], state.obs["agent_pos"])

        def body(c, t):
            s, carry = c
            # One key per step for the batch (a stochastic policy draws other noise here
            # than in the gym-pusht loop; the same in distribution).
            key = jax.random.fold_in(jax.random.key(cfg.seed), t)
            carry, action = policy.act(carry, s.obs["pixels"], s.obs["agent_pos"], key)
            s = jax.vmap(env.step)(s, action)
            return (s, carry), s.metrics["coverage"]

        (final, _), coverage = jax.lax.scan(body, (state, carry), jnp.arange(cfg.steps))
        return coverage.max(0), final.metrics["success"]

    args = (jnp.asarray(blocks), jnp.asarray(tools))
    run = jax.jit(rollout).lower(*args).compile()  # compiled first, not timed
    t0 = time.perf_counter()
    peak, success = jax.block_until_ready(run(*args))
    seconds = time.perf_counter() - t0
    peak = np.asarray(peak)
    return _summary(peak > COVERAGE_SUCCESS, np.asarray(success) > 0, peak, seconds)


def paired(a: list[int], b: list[int]) -> dict:
    """Paired comparison of two per-episode success lists: the discordant episodes and
    the 95% interval of the difference of rates (normal approximation of McNemar's)."""
    a_, b_ = np.asarray(a, bool), np.asarray(b, bool)
    n = len(a_)
    only_a, only_b = int(np.sum(a_ & ~b_)), int(np.sum(~a_ & b_))
    diff = (only_a - only_b) / n
    se = np.sqrt(max(only_a + only_b - (only_a - only_b) ** 2 / n, 0.0)) / n
    return {
        "only_gym_pusht": only_a,
        "only_ours": only_b,
        "difference": diff,
        "ci95": [diff - 1.96 * se, diff + 1.96 * se],
        # The binomial noise of one rate at this episode count, for reference.
        "binomial_se": float(np.sqrt(max(a_.mean() * (1 - a_.mean()), 1e-12) / n)),
    }


def roundtrip(cfg: RoundTripConfig, progress: bool = True) -> dict:
    """Both loops over the same episodes, their figures and the paired comparisons."""
    if cfg.episodes < 1 or cfg.steps < 1 or cfg.size < 8:
        raise ValueError(
            f"--episodes and --steps must be >= 1 and --size >= 8, got {cfg.episodes}, "
            f"{cfg.steps}, {cfg.size}"
        )
    policy = perception_expert() if cfg.run_dir is None else run_policy(cfg.run_dir)
    cfg = dataclasses.replace(cfg, size=policy.size or cfg.size)
    blocks, tools = gym_pusht_initial_states(cfg.episodes, cfg.seed)
    ref = run_gym_pusht(policy, cfg, progress)
    ours = run_ours(policy, cfg, blocks, tools)
    out = {
        "policy": policy.name,
        "episodes": cfg.episodes,
        "steps": cfg.steps,
        "seed": cfg.seed,
        "size": cfg.size,
        "device": str(jax.devices()[0]),
        "gym_pusht": ref,
        "ours": ours,
        "paired": {
            k: paired(ref["per_episode"][k], ours["per_episode"][k])
            for k in ("success_cov95", "success_2cm_10deg")
        },
    }
    return out


def main(cfg: RoundTripConfig) -> dict:
    out = roundtrip(cfg)
    for name in ("gym_pusht", "ours"):
        r = out[name]
        print(
            f"{name:>9}: success cov>0.95 {r['success_cov95']:.3f}, 2 cm / 10 deg "
            f"{r['success_2cm_10deg']:.3f}, mean max coverage {r['max_coverage']:.3f}, "
            f"{r['episodes_per_s']:.2f} episodes/s"
        )
    for k, p in out["paired"].items():
        print(f"{k}: only gym-pusht {p['only_gym_pusht']}, only ours {p['only_ours']}, "
              f"difference {p['difference']:+.3f} (95% CI {p['ci95'][0]:+.3f} .. "
              f"{p['ci95'][1]:+.3f})")  # fmt: skip
    if cfg.out is not None:
        cfg.out.parent.mkdir(parents=True, exist_ok=True)
        cfg.out.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main(tyro.cli(RoundTripConfig))
