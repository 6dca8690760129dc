"""Success, time-to-success and Signal Temporal Logic (STL) metrics.

Implements the goal-driven evaluation criteria of Montejo & Iturrate,
"Evaluating the Out-of-Distribution Generalization of Robot Diffusion Policies
under the DINOv2 Visual Encoder" (Sec. III-B, Eq. 5-10): motion detection
``mu1``, translational / rotational motion accuracy ``mu2t`` / ``mu2r``, time
within the target area ``mu3``, and the success rate defined after Eq. 10.
``coverage_metrics`` reduces a per-step goal coverage (Push-T's) to the figures the
Push-T benchmark reports.

Everything is a pure ``jnp`` function over batch-first arrays, so it runs under
``jax.jit`` (with ``interval`` and ``rot_kind`` static) and ``jax.vmap``:

    metrics_fn = jax.jit(stl_metrics, static_argnames=("interval", "rot_kind"))

Orientations are either a planar yaw angle (``rot_kind="yaw"``, radians) or a
unit quaternion in MuJoCo's ``(w, x, y, z)`` Hamilton convention
(``rot_kind="quat"``).
"""

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

RotKind = Literal["yaw", "quat"]

# Displacements (m) and rotation vectors (rad) shorter than this count as "no
# motion" for the accuracy criterion (Eq. 7-8); so do goal vectors this short.
MOTION_EPS = 1e-9

# Below this vector-part norm the quaternion log map uses its small-angle limit.
_SMALL_ANGLE = 1e-6


def _check_rot_kind(rot_kind: str) -> None:
    if rot_kind not in ("yaw", "quat"):
        raise ValueError(f"rot_kind must be 'yaw' or 'quat'; got {rot_kind!r}")


def _safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm whose value and gradient are finite (0) at the origin."""
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > 0.0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wraps angles to the half-open interval (-pi, pi].

    Angles already inside the interval are returned bit-for-bit unchanged, so a
    yaw error of exactly ``margin_r`` stays exactly on the success boundary.

    Args:
      angle: [...] angles in radians.

    Returns:
      [...] equivalent angles in (-pi, pi].
    """
    angle = jnp.asarray(angle)
    wrapped = jnp.pi - jnp.mod(jnp.pi - angle, 2.0 * jnp.pi)
    inside = (angle > -jnp.pi) & (angle <= jnp.pi)
    return jnp.where(inside, angle, wrapped)


def yaw_to_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion of a rotation by ``yaw`` about +z.

    Args:
      yaw: [...] angles in radians.

    Returns:
      [..., 4] unit quaternions ``(cos(yaw/2), 0, 0, sin(yaw/2))``, wxyz.
    """
    half = 0.5 * jnp.asarray(yaw)
    zero = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1)


def quat_conjugate(q: jax.Array) -> jax.Array:
    """Conjugate ``(w, -x, -y, -z)``; the inverse rotation of a unit quaternion.

    Args:
      q: [..., 4] quaternions, wxyz.

    Returns:
      [..., 4] conjugates.
    """
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product ``a * b`` (MuJoCo's ``mju_mulQuat``): R(a b) = R(a) R(b).

    Args:
      a: [..., 4] quaternions, wxyz.
      b: [..., 4] quaternions, wxyz (broadcast against ``a``).

    Returns:
      [..., 4] products, wxyz.
    """
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_log(q: jax.Array) -> jax.Array:
    """Log map SO(3) -> so(3): the rotation vector ``angle * axis`` of ``q``.

    ``q`` and ``-q`` give the same result (the double cover is resolved by
    taking ``w >= 0``), so the angle is the shortest one, in [0, pi]. The
    result does not depend on the norm of ``q``. Near the identity the limit
    ``2 v / w`` is used, so value and gradient stay finite.

    Args:
      q: [..., 4] non-zero quaternions, wxyz.

    Returns:
      [..., 3] rotation vectors in radians, ``|result| <= pi``.
    """
    q = q * jnp.where(q[..., :1] < 0.0, -1.0, 1.0)
    w, v = q[..., 0], q[..., 1:]
    n = _safe_norm(v)
    small = n < _SMALL_ANGLE * jnp.abs(w)
    angle = 2.0 * jnp.arctan2(n, w)
    scale = jnp.where(small, 2.0 / jnp.where(small, w, 1.0), angle / jnp.where(small, 1.0, n))
    return v * scale[..., None]


def rotation_delta(rot_a: jax.Array, rot_b: jax.Array, *, rot_kind: RotKind) -> jax.Array:
    """Rotation taking ``rot_a`` to ``rot_b``, expressed in the frame of ``rot_a``.

    Args:
      rot_a: [...] yaw (rad) or [..., 4] quaternions (wxyz).
      rot_b: same layout as ``rot_a`` (broadcastable).
      rot_kind: ``"yaw"`` or ``"quat"``.

    Returns:
      yaw: [...] ``wrap(rot_b - rot_a)`` in (-pi, pi].
      quat: [..., 3] ``log(R_a^T R_b)``, the rotation vector of ``conj(a) b``.
    """
    _check_rot_kind(rot_kind)
    if rot_kind == "yaw":
        return wrap_angle(rot_b - rot_a)
    return quat_log(quat_multiply(quat_conjugate(rot_a), rot_b))


def rotation_angle(rot_a: jax.Array, rot_b: jax.Array, *, rot_kind: RotKind) -> jax.Array:
    """Geodesic angle between two orientations, in [0, pi].

    Args:
      rot_a: [...] yaw (rad) or [..., 4] quaternions (wxyz).
      rot_b: same layout as ``rot_a`` (broadcastable).
      rot_kind: ``"yaw"`` or ``"quat"``.

    Returns:
      [...] angle of ``R_a^T R_b`` in radians.
    """
    _check_rot_kind(rot_kind)
    if rot_kind == "yaw":
        return jnp.abs(wrap_angle(rot_b - rot_a))
    rel = quat_multiply(quat_conjugate(rot_a), rot_b)
    return 2.0 * jnp.arctan2(_safe_norm(rel[..., 1:]), jnp.abs(rel[..., 0]))


def se3_distance(
    pos: jax.Array,
    rot: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    margin_t: float = 0.02,
    margin_r: float = 0.1745,
    *,
    rot_kind: RotKind = "yaw",
) -> jax.Array:
    """Normalised pose distance d_SE(3)(T, T*) of Criterion 3 (Eq. 9).

    d = max(|p - p*| / margin_t, angle(R, R*) / margin_r).

    The paper asks only that d be > 1 outside the success margin, exactly 1 on
    its boundary and < 1 inside, where "inside" means within 2 cm AND within
    10 degrees of the target. The max-norm of the two normalised errors is the
    choice whose sub-level set {d <= 1} is exactly that region (a sum or a
    Euclidean combination would cut its corners and reject poses that are
    within both margins), and 1 - d then falls linearly to 0 at whichever
    margin is closer to being violated.

    Args:
      pos: [..., D] positions (m).
      rot: [...] yaw (rad) or [..., 4] quaternions (wxyz), per ``rot_kind``.
      target_pos: [..., D] target positions, broadcast against ``pos``.
      target_rot: target orientations, same layout as ``rot`` (broadcastable).
      margin_t: translational success margin (m); the paper's 2 cm.
      margin_r: rotational success margin (rad); the paper's 0.1745 (10 deg).
      rot_kind: ``"yaw"`` or ``"quat"`` (static).

    Returns:
      [...] non-negative distances; < 1 exactly when inside both margins.

    Raises:
      ValueError: on an unknown ``rot_kind`` or mismatched trailing dims.
    """
    _check_rot_kind(rot_kind)
    pos, target_pos = jnp.asarray(pos), jnp.asarray(target_pos)
    rot, target_rot = jnp.asarray(rot), jnp.asarray(target_rot)
    if pos.shape[-1:] != target_pos.shape[-1:]:
        raise ValueError(
            f"pos and target_pos must share the last dim D; got {pos.shape} and {target_pos.shape}"
        )
    if rot_kind == "quat" and (rot.shape[-1:] != (4,) or target_rot.shape[-1:] != (4,)):
        raise ValueError(
            f"rot_kind='quat' expects [..., 4] quaternions; got rot {rot.shape}, "
            f"target_rot {target_rot.shape}"
        )
    dist_t = _safe_norm(pos - target_pos) / margin_t
    dist_r = rotation_angle(rot, target_rot, rot_kind=rot_kind) / margin_r
    return jnp.maximum(dist_t, dist_r)


def _cosine(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Cosine <a, b> / (|a| |b|) over the last axis, 0 where either is ~0.

    Returns:
      (cosine [...] clipped to [-1, 1], defined [...] bool: both norms >= eps).
    """
    na, nb = _safe_norm(a), _safe_norm(b)
    defined = (na >= MOTION_EPS) & (nb >= MOTION_EPS)
    cos = jnp.sum(a * b, axis=-1) / jnp.where(defined, na * nb, 1.0)
    return jnp.where(defined, jnp.clip(cos, -1.0, 1.0), 0.0), defined


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of ``x`` over the last axis where ``mask``; 0 where the mask is empty."""
    count = jnp.sum(mask, axis=-1)
    total = jnp.sum(jnp.where(mask, x, 0.0), axis=-1)
    return total / jnp.maximum(count, 1)


def _validate(pos, rot, target_pos, target_rot, valid, interval, rot_kind) -> None:
    """Trace-time shape checks for :func:`stl_metrics`; raises ValueError."""
    _check_rot_kind(rot_kind)
    if isinstance(interval, bool) or not isinstance(interval, int | np.integer):
        raise ValueError(f"interval must be a Python int (static); got {interval!r}")
    if interval < 1:
        raise ValueError(f"interval must be >= 1 recorded steps; got {interval}")
    if pos.ndim != 3 or pos.shape[-1] not in (2, 3):
        raise ValueError(f"pos must be [B, T, D] with D in (2, 3); got shape {pos.shape}")
    b, t, d = pos.shape
    want_rot = (b, t) if rot_kind == "yaw" else (b, t, 4)
    want_target_rot = (b,) if rot_kind == "yaw" else (b, 4)
    for name, got, want in (
        ("rot", rot.shape, want_rot),
        ("target_pos", target_pos.shape, (b, d)),
        ("target_rot", target_rot.shape, want_target_rot),
        ("valid", None if valid is None else valid.shape, (b, t)),
    ):
        if got is not None and got != want:
            raise ValueError(
                f"{name} must have shape {want} for pos {pos.shape} and "
                f"rot_kind={rot_kind!r}; got {got}"
            )
    if valid is not None and valid.dtype != jnp.bool_:
        raise ValueError(f"valid must be a bool mask; got dtype {valid.dtype}")
    num_samples = (t - 1) // interval + 1
    if num_samples < 2:
        raise ValueError(
            f"need at least 2 samples (T > interval) to form one interval; got "
            f"T={t}, interval={interval} -> {num_samples} sample(s)"
        )


def _motion_scores(
    s_pos: jax.Array,
    s_rot: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    pair: jax.Array,
    rot_kind: RotKind,
    delta_t: float,
    delta_w: float,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Eq. 5-8 on subsampled poses [B, K, ...]; ``pair`` [B, K-1] marks valid intervals.

    Returns:
      (mu1, mu2t, mu2r), each [B].
    """
    prev_pos, prev_rot = s_pos[:, :-1], s_rot[:, :-1]
    d = s_pos[:, 1:] - prev_pos  # [B, N, D] displacement p(t) - p(t - dt)
    g = target_pos[:, None] - prev_pos  # [B, N, D] goal direction p* - p(t - dt)
    r = rotation_delta(prev_rot, s_rot[:, 1:], rot_kind=rot_kind)
    v = rotation_delta(prev_rot, target_rot[:, None], rot_kind=rot_kind)
    if rot_kind == "yaw":  # scalars as 1-vectors: the cosine becomes sign(r) sign(v)
        r, v = r[..., None], v[..., None]
    moved = (_safe_norm(d) > delta_t) | (_safe_norm(r) > delta_w)  # Eq. 5
    cos_t, moving_t = _cosine(d, g)  # Eq. 7, translation
    cos_r, moving_r = _cosine(r, v)  # Eq. 7, rotation
    mu1 = _masked_mean(moved.astype(d.dtype), pair)  # Eq. 6
    mu2t = _masked_mean(cos_t, moving_t & pair)  # Eq. 8 over U^t
    mu2r = _masked_mean(cos_r, moving_r & pair)  # Eq. 8 over U^r
    return mu1, mu2t, mu2r


def stl_metrics(
    pos: jax.Array,
    rot: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    valid: jax.Array | None = None,
    *,
    interval: int,
    rot_kind: RotKind = "yaw",
    delta_t: float = 0.005,
    delta_w: float = 0.0873,
    margin_t: float = 0.02,
    margin_r: float = 0.1745,
) -> dict[str, jax.Array]:
    """STL evaluation metrics (Eq. 5-10) and success for a batch of episodes.

    Poses are subsampled at recorded steps 0, interval, 2 interval, ... (the
    paper's sampling period dt = 1 s is ``interval`` recorded steps). With K
    valid samples t = 0..N, N = K - 1 is the number of intervals between
    consecutive samples, and every per-sample signal below is indexed by the
    interval's end t = 1..N:

    * ``mu1`` (Eq. 5-6) = #{t : |dp(t)| > delta_t or |dw(t)| > delta_w} / N,
      with dp, dw the translation and rotation between samples t-1 and t.
    * ``mu2t``, ``mu2r`` (Eq. 7-8): mean cosine between the motion and the
      direction to the target, over the moving samples U only. Translation:
      d = p(t) - p(t-dt) against g = p* - p(t-dt). Rotation: for yaw,
      r = wrap(w(t) - w(t-dt)) against v = wrap(w* - w(t-dt)), so the cosine
      is sign(r) sign(v); for quaternions, rotation vectors in the frame of
      the previous sample, r = log(R_prev^T R_t) and v = log(R_prev^T R*).
      A sample is in U when both vectors are at least ``MOTION_EPS`` long
      (the paper's "exclude non-motion samples"; unlike the literal
      mu != 0, a move exactly perpendicular to g is kept and scores 0). If U
      is empty (nothing moved) the score is 0.
    * ``mu3`` (Eq. 9-10) = sum_{t=1..N} max(0, 1 - d_SE3(t)) / N; like Eq. 10
      it skips the initial pose t = 0, which the policy did not produce.
    * ``success`` (after Eq. 10): mu3 > 0, i.e. d_SE3 < 1, at the episode's
      last valid recorded step (the end of the evaluation, tau). This is the
      last sample whenever T_valid - 1 is a multiple of ``interval``.
    * ``time_to_success``: first recorded step (full resolution) with
      d_SE3 < 1, -1 if none; ``time_to_success >= 0`` means succeeded ever.

    Division by N or |U| is guarded (empty sets give 0), norms are safe at 0,
    so values and gradients are finite even for a block that never moves.

    Args:
      pos: [B, T, D] object positions (m), D in {2, 3}.
      rot: [B, T] yaw (rad) or [B, T, 4] quaternions (wxyz), per ``rot_kind``.
      target_pos: [B, D] target positions.
      target_rot: [B] target yaw or [B, 4] target quaternions.
      valid: optional [B, T] bool; False marks steps after an episode ended.
        Treated as a prefix mask: everything after the first False is ignored.
      interval: recorded steps per sampling period (static), >= 1.
      rot_kind: ``"yaw"`` or ``"quat"`` (static).
      delta_t: motion threshold on translation (m), Eq. 5; 5 mm.
      delta_w: motion threshold on rotation (rad), Eq. 5; ~5 deg.
      margin_t: translational success margin (m); 2 cm.
      margin_r: rotational success margin (rad); ~10 deg.

    Returns:
      Dict of [B] arrays: "mu1", "mu2t", "mu2r", "mu3" (float), "success"
      (bool), "time_to_success" (int32, recorded steps).

    Raises:
      ValueError: if shapes disagree (message gives expected vs got), D is not
        2 or 3, ``interval`` < 1, or T yields fewer than 2 samples.
    """
    pos, rot = jnp.asarray(pos), jnp.asarray(rot)
    target_pos, target_rot = jnp.asarray(target_pos), jnp.asarray(target_rot)
    valid = None if valid is None else jnp.asarray(valid)
    _validate(pos, rot, target_pos, target_rot, valid, interval, rot_kind)
    if valid is None:
        valid = jnp.ones(pos.shape[:2], dtype=bool)
    valid = jnp.cumprod(valid, axis=1).astype(bool)  # [B, T] prefix mask

    dist = se3_distance(  # [B, T] d_SE3 at full resolution
        pos, rot, target_pos[:, None], target_rot[:, None], margin_t, margin_r, rot_kind=rot_kind
    )
    mu3_full = jnp.maximum(0.0, 1.0 - dist)  # Eq. 9
    pair = valid[:, ::interval][:, 1:]  # [B, N]; prefix mask => both ends valid
    mu1, mu2t, mu2r = _motion_scores(
        pos[:, ::interval],
        rot[:, ::interval],
        target_pos,
        target_rot,
        pair,
        rot_kind,
        delta_t,
        delta_w,
    )
    mu3 = _masked_mean(mu3_full[:, ::interval][:, 1:], pair)  # Eq. 10

    length = jnp.sum(valid, axis=1)  # [B] valid recorded steps
    last = jnp.maximum(length - 1, 0)[:, None]
    success = (length > 0) & (jnp.take_along_axis(mu3_full, last, axis=1)[:, 0] > 0.0)
    inside = valid & (dist < 1.0)
    first = jnp.argmax(inside, axis=1)
    time_to_success = jnp.where(jnp.any(inside, axis=1), first, -1).astype(jnp.int32)
    return {
        "mu1": mu1,
        "mu2t": mu2t,
        "mu2r": mu2r,
        "mu3": mu3,
        "success": success,
        "time_to_success": time_to_success,
    }


_METRIC_KEYS = ("mu1", "mu2t", "mu2r", "mu3", "success", "time_to_success")


def summarize(metrics: dict[str, jax.Array]) -> dict[str, float]:
    """Batch means of :func:`stl_metrics` output, as Python floats (host side).

    ``mu1``, ``mu2t``, ``mu2r``, ``mu3`` and ``success`` (the success rate) are
    plain means over episodes; an episode with an empty U set counts with its
    score of 0. ``succeeded_ever`` is the fraction of episodes that entered the
    target region at some step. ``time_to_success`` is the mean over those
    episodes only (in recorded steps), and NaN when no episode ever entered it,
    since there is no time to average.

    Args:
      metrics: dict of [B] arrays as returned by :func:`stl_metrics`.

    Returns:
      Dict with keys "mu1", "mu2t", "mu2r", "mu3", "success",
      "succeeded_ever", "time_to_success".

    Raises:
      ValueError: if a key is missing.
    """
    missing = [k for k in _METRIC_KEYS if k not in metrics]
    if missing:
        raise ValueError(f"metrics is missing keys {missing}; expected {list(_METRIC_KEYS)}")
    host = {k: np.asarray(metrics[k]) for k in _METRIC_KEYS}
    out = {k: float(np.mean(host[k].astype(np.float64))) for k in _METRIC_KEYS[:5]}
    reached = host["time_to_success"] >= 0
    out["succeeded_ever"] = float(np.mean(reached))
    tts = host["time_to_success"][reached]
    out["time_to_success"] = float(np.mean(tts)) if tts.size else float("nan")
    return out


# Coverage above which a step counts as solved in the Push-T benchmark (gym-pusht's and
# Diffusion Policy's ``success_threshold``; their reward is min(coverage / 0.95, 1)).
COVERAGE_SUCCESS = 0.95
# Per-episode results of ``coverage_metrics``, in report order.
COVERAGE_KEYS = ("success_cov95", "max_coverage", "dp_score", "final_coverage")


def coverage_metrics(coverage: np.ndarray | jax.Array) -> dict[str, np.ndarray | jax.Array]:
    """Per-episode figures from the covered fraction of the goal at every step.

    * ``success_cov95``: coverage > 0.95 at some step, the benchmark's success
      (gym-pusht's ``is_success``, which also ends its episodes).
    * ``max_coverage``: the episode's largest coverage.
    * ``dp_score``: the episode's largest reward min(coverage / 0.95, 1); its mean
      over episodes is Diffusion Policy's Push-T score ("mean_score", the mean max
      reward).
    * ``final_coverage``: coverage at the last step.

    Works on NumPy and JAX arrays alike (under ``jit`` too).

    Args:
      coverage: [E, T] coverage per episode and step, the final state last.

    Returns:
      Dict of [E] arrays keyed by ``COVERAGE_KEYS``.
    """
    peak = coverage.max(-1)
    return {
        "success_cov95": (coverage > COVERAGE_SUCCESS).any(-1),
        "max_coverage": peak,
        "dp_score": (peak / COVERAGE_SUCCESS).clip(0.0, 1.0),
        "final_coverage": coverage[..., -1],
    }
