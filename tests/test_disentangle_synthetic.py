"""Tiny learning run: DisDP's disentanglement losses separate a synthetic multi-view latent.

The problem (DisDP Sec. 3.3 in miniature): every state ``b`` has a shared latent ``s[b]``
seen by all ``C`` views and, per view ``c``, a private latent ``p[b, c]``; view ``c``
observes ``x[b, c] = A_c [s[b]; p[b, c]] + noise`` with a fixed random mixing matrix
``A_c``. Per-view linear heads give a shared embedding ``v[b, c]`` and a private one
``u[b, c]``; a per-view linear decoder reconstructs ``x[b, c]`` from ``[v; u]`` (the
stand-in for the policy loss, which needs all the information). Two models are trained
from the same initialisation on the same batches, in one jitted scan vmapped over the
loss weights:

* **disentangled**: ``recon + L_disent + L_ortho`` (Eq. 12-14, ``lambda = 1``);
* **baseline**: ``recon + L_ortho``, i.e. the same model with only ``L_disent`` ablated,
  the fair comparison for the claim that ``L_disent`` is what separates the latents.

Linear probes (least squares with an intercept) are fitted on held-out samples and
scored on others. Forward probes (embedding -> latent) show the information is there:
R^2 >= 0.9 for ``v -> s`` and ``u[:, c] -> p[:, c]``. They cannot tell the models apart:
a full-rank linear head is invertible, so a linear probe on its output scores exactly
what one on the raw view does (both models get 0.996 / 0.994 here), and a component a
thousand times smaller than the rest is still decoded, so forward "leakage" probes
(``v -> p``) are near 1 for both. What ``L_disent`` changes is what the embeddings are
made of, measured by reverse probes (latent -> embedding): the share of an embedding's
variance that is a linear function of a latent. With ``L_disent`` the shared embedding is
99% ``s`` (under 1% ``p``); without it, about 30% ``s`` and 70% ``p``. The private side
moves less: ``L_disent`` raises the share of ``p`` in ``u`` (0.54 vs 0.33 at this seed,
by 0.10-0.55 over seeds 0-4) but does not remove ``s`` from it (Eq. 11 only asks ``u`` to
tell cameras apart; Eq. 13 is a per-sample cosine, not a subspace constraint).
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjxrobust.representation.contrastive import disentanglement_loss, orthogonality_loss

C = 3  # views
DIM_S, DIM_P, DIM_X = 2, 2, 8  # shared latent, private latent (per view), observation
DIM_E = 8  # width of each embedding (v and u alike: orthogonality_loss needs equal widths)
NOISE = 0.05  # observation noise std
B, STEPS, LR = 32, 200, 1e-2
NUM_PROBE = 2000  # held-out samples: half fit the probes, half score them
FAST_COMPILE = {"xla_backend_optimization_level": 0}
SEED = 2


def sample_views(key: jax.Array, mixing: jax.Array, num: int):
    """Draws states and their views.

    Args:
      key: PRNG key.
      mixing: [C, DIM_X, DIM_S + DIM_P] per-view mixing matrices ``A_c``.
      num: number of states.

    Returns:
      ``(s [num, DIM_S], p [num, C, DIM_P], x [num, C, DIM_X])``.
    """
    key_s, key_p, key_noise = jax.random.split(key, 3)
    s = jax.random.normal(key_s, (num, DIM_S))  # s ~ N(0, I)
    p = jax.random.normal(key_p, (num, C, DIM_P))  # p[:, c] ~ N(0, I), independent of s
    z = jnp.concatenate([jnp.broadcast_to(s[:, None], (num, C, DIM_S)), p], -1)
    noise = NOISE * jax.random.normal(key_noise, (num, C, DIM_X))  # ~ N(0, NOISE^2 I)
    return s, p, jnp.einsum("cij,ncj->nci", mixing, z) + noise


def init_params(key: jax.Array) -> dict:
    """Per-view linear heads (shared ``s_*``, private ``p_*``) and decoder ``d_*``."""
    keys = jax.random.split(key, 3)

    def dense(k, fan_in, fan_out):  # [C, fan_in, fan_out] ~ N(0, 1 / fan_in)
        return jax.random.normal(k, (C, fan_in, fan_out)) / np.sqrt(fan_in)

    return {
        "s_w": dense(keys[0], DIM_X, DIM_E),
        "s_b": jnp.zeros((C, DIM_E)),
        "p_w": dense(keys[1], DIM_X, DIM_E),
        "p_b": jnp.zeros((C, DIM_E)),
        "d_w": dense(keys[2], 2 * DIM_E, DIM_X),
        "d_b": jnp.zeros((C, DIM_X)),
    }


def embed(params: dict, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[N, C, DIM_X] views -> shared ``v`` and private ``u`` embeddings, [N, C, DIM_E] each."""
    v = jnp.einsum("nci,cio->nco", x, params["s_w"]) + params["s_b"]
    u = jnp.einsum("nci,cio->nco", x, params["p_w"]) + params["p_b"]
    return v, u


def loss_fn(params: dict, x: jax.Array, lambda_disent: jax.Array) -> jax.Array:
    """``recon + lambda_disent L_disent + L_ortho`` on one batch of views [B, C, DIM_X]."""
    v, u = embed(params, x)
    code = jnp.concatenate([v, u], -1)
    recon = jnp.einsum("nci,cio->nco", code, params["d_w"]) + params["d_b"]
    recon_loss = jnp.mean(jnp.square(recon - x))
    return recon_loss + lambda_disent * disentanglement_loss(v, u) + orthogonality_loss(v, u)


@struct.dataclass
class _Carry:
    params: dict  # init_params' tree
    opt_state: optax.OptState


def train(key: jax.Array, mixing: jax.Array, lambda_disent: jax.Array) -> tuple[dict, jax.Array]:
    """``STEPS`` Adam updates on fresh batches, in one scan.

    Returns:
      The trained params and the [STEPS] losses.
    """
    key_init, key_data = jax.random.split(key)
    optimizer = optax.adam(LR)
    params = init_params(key_init)
    # Fresh states for every step, drawn up front and scanned over.
    batches = sample_views(key_data, mixing, STEPS * B)[2].reshape(STEPS, B, C, DIM_X)

    def update_body(carry: _Carry, x: jax.Array):
        loss, grads = jax.value_and_grad(loss_fn)(carry.params, x, lambda_disent)
        updates, opt_state = optimizer.update(grads, carry.opt_state, carry.params)
        return _Carry(optax.apply_updates(carry.params, updates), opt_state), loss

    carry, losses = jax.lax.scan(update_body, _Carry(params, optimizer.init(params)), batches)
    return carry.params, losses


def probe_r2(features: np.ndarray, targets: np.ndarray) -> float:
    """R^2 of a least-squares linear probe (with intercept) fitted on the first half of the
    rows and scored on the second: ``1 - sum(residual^2) / sum((t - mean t)^2)`` over all
    target columns."""
    half = features.shape[0] // 2
    design = np.concatenate([features, np.ones((features.shape[0], 1))], 1)
    weights = np.linalg.lstsq(design[:half], targets[:half], rcond=None)[0]
    residual = targets[half:] - design[half:] @ weights
    centred = targets[half:] - targets[half:].mean(0)
    return float(1.0 - np.sum(residual**2) / np.sum(centred**2))


def run_experiment(key: jax.Array):
    """Trains both models (vmapped over ``lambda_disent``) and embeds held-out states.

    Returns:
      ``losses [2, STEPS]``, held-out ``s [NUM_PROBE, DIM_S]``, ``p [NUM_PROBE, C, DIM_P]``
      and each model's embeddings ``v, u [2, NUM_PROBE, C, DIM_E]`` (model 0 disentangled,
      model 1 the baseline).
    """
    key_mix, key_train, key_probe = jax.random.split(key, 3)
    mixing = jax.random.normal(key_mix, (C, DIM_X, DIM_S + DIM_P)) / 2  # entries ~ N(0, 1/4)
    lambdas = jnp.array([1.0, 0.0])  # lambda_disent of [disentangled, baseline]
    params, losses = jax.vmap(train, (None, None, 0))(key_train, mixing, lambdas)
    s, p, x = sample_views(key_probe, mixing, NUM_PROBE)
    v, u = jax.vmap(embed, (0, None))(params, x)
    return losses, s, p, v, u


def probe_report(s: np.ndarray, p: np.ndarray, v: np.ndarray, u: np.ndarray) -> dict:
    """Probe scores of one model, worst view first (min of what should be high, max of
    what should be low); the arrays as ``run_experiment`` returns them, for one model."""
    views = range(C)
    return {
        "v->s": min(probe_r2(v[:, c], s) for c in views),
        "u->p": min(probe_r2(u[:, c], p[:, c]) for c in views),
        # Share of the embedding's variance linearly explained by a latent (reverse probes).
        "v<-s": min(probe_r2(s, v[:, c]) for c in views),
        "v<-p": max(probe_r2(p[:, c], v[:, c]) for c in views),
        "u<-p": min(probe_r2(p[:, c], u[:, c]) for c in views),
        "u<-s": max(probe_r2(s, u[:, c]) for c in views),
    }


def test_disentanglement_loss_separates_shared_and_private_latents():
    experiment = jax.jit(run_experiment, compiler_options=FAST_COMPILE)
    losses, s, p, v, u = (np.asarray(a) for a in experiment(jax.random.key(SEED)))
    assert np.all(np.isfinite(losses))
    full, base = (probe_report(s, p, v[i], u[i]) for i in range(2))
    print("disentangled", {k: round(r, 3) for k, r in full.items()})
    print("baseline    ", {k: round(r, 3) for k, r in base.items()})
    # The information is there: each embedding linearly predicts its latent.
    assert full["v->s"] >= 0.9
    assert full["u->p"] >= 0.9
    # The shared embedding is made of the shared latent only with L_disent ...
    assert full["v<-s"] >= 0.9
    assert full["v<-p"] <= 0.05
    # ... and measurably not without it.
    assert base["v<-s"] <= full["v<-s"] - 0.3
    assert base["v<-p"] >= full["v<-p"] + 0.3
    # The private embedding holds more of its own view's latent with L_disent.
    assert full["u<-p"] >= base["u<-p"] + 0.05
