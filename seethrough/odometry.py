"""Wheel odometry: the odometry motion model, dead reckoning and simulated runs.

SLAM (Sec. III of the paper, mapping with unknown poses) takes the robot's
odometry inputs u_{1:t-1} instead of its poses q_{1:t}.  This module holds the
*odometry motion model* p(q_t | q_{t-1}, u_{t-1}) of Thrun, Burgard and Fox,
*Probabilistic Robotics* (2005), Sec. 5.4: the relative motion between two
odometry poses is split into a first rotation δrot1, a translation δtrans and
a second rotation δrot2,

    δrot1  = atan2(ȳ' − ȳ, x̄' − x̄) − θ̄,
    δtrans = √((x̄' − x̄)² + (ȳ' − ȳ)²),
    δrot2  = θ̄' − θ̄ − δrot1,

and each part is perturbed by zero-mean Gaussian noise of variance

    var(δrot1)  = a1 δrot1² + a2 δtrans²,
    var(δtrans) = a3 δtrans² + a4 (δrot1² + δrot2²),
    var(δrot2)  = a1 δrot2² + a2 δtrans²

(Table 5.6 of the book).  A simulated robot's odometer integrates the noisy
parts, so its reported poses drift away from the truth (dead reckoning).

Poses are ``(x, y, θ)`` in metres and radians; a trajectory is a ``(T, 3)``
array; odometry increments ``u`` are ``(δrot1, δtrans, δrot2)`` rows.

Backward motion.  For a robot that backs up, δrot1 is close to ±π and the
book's variances would treat it as a half turn; as in ROS's AMCL the rotations
entering the *variances* are reduced to min(|δ|, π − |δ|), so that backing up
is as noisy as driving forward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from seethrough._validation import check_array, check_rng, check_scalar, fail

__all__ = [
    "OdometryNoise",
    "compose",
    "integrate_odometry",
    "motion_increments",
    "motion_moments",
    "sample_motion",
    "simulate_odometry",
    "simulate_run",
    "wrap_angle",
]

# Below this translation (metres) the heading of the translation is undefined:
# the motion is taken as a pure rotation (δrot1 = 0).
_MIN_TRANSLATION = 1e-9


@dataclass(frozen=True, kw_only=True)
class OdometryNoise:
    """Noise parameters a1..a4 of the odometry motion model (Thrun et al., Table 5.6).

    Parameters
    ----------
    a1 : float, default 0.02
        Rotation variance per squared rotation (dimensionless).
    a2 : float, default 0.005
        Rotation variance per squared translation (rad²/m²).
    a3 : float, default 0.01
        Translation variance per squared translation (dimensionless).
    a4 : float, default 0.001
        Translation variance per squared rotation (m²/rad²).

    The defaults correspond to a standard deviation of about 14 % of a
    rotation and 10 % of a translation, plus 0.07 rad of heading per metre
    driven: a cheap differential-drive base.  ``OdometryNoise.none()`` is the
    noiseless model.
    """

    a1: float = 0.02
    a2: float = 0.005
    a3: float = 0.01
    a4: float = 0.001

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "a3", "a4"):
            check_scalar(f"noise.{name}", getattr(self, name), low=0.0)

    @classmethod
    def none(cls) -> OdometryNoise:
        """The noiseless model (perfect odometry)."""
        return cls(a1=0.0, a2=0.0, a3=0.0, a4=0.0)

    def variances(self, u: np.ndarray) -> np.ndarray:
        """Variances of ``(δrot1, δtrans, δrot2)`` for increments ``u`` (``(..., 3)``)."""
        u = np.asarray(u, dtype=float)
        r1 = _reduced_rotation(u[..., 0])
        tr = u[..., 1]
        r2 = _reduced_rotation(u[..., 2])
        return np.stack(
            [
                self.a1 * r1**2 + self.a2 * tr**2,
                self.a3 * tr**2 + self.a4 * (r1**2 + r2**2),
                self.a1 * r2**2 + self.a2 * tr**2,
            ],
            axis=-1,
        )


def wrap_angle(theta: Any) -> np.ndarray:
    """Angles wrapped to ``[-π, π)``."""
    return (np.asarray(theta, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _reduced_rotation(delta: np.ndarray) -> np.ndarray:
    # A rotation close to ±π is a robot backing up: count it as its distance to
    # the nearer of 0 and π (AMCL's convention), see the module docstring.
    a = np.abs(wrap_angle(delta))
    return np.minimum(a, np.pi - a)


def _check_poses(name: str, poses: Any) -> np.ndarray:
    arr = check_array(name, poses)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        fail(name, "poses (x, y, theta) shaped (3,) or (n, 3)", arr)
    return arr


def compose(pose: Any, u: Any) -> np.ndarray:
    """Apply odometry increments ``u = (δrot1, δtrans, δrot2)`` to ``pose``.

    ``x' = x + δtrans cos(θ + δrot1)``, ``y' = y + δtrans sin(θ + δrot1)``,
    ``θ' = θ + δrot1 + δrot2`` (wrapped).  Broadcasts over leading axes.
    """
    pose = np.asarray(pose, dtype=float)
    u = np.asarray(u, dtype=float)
    heading = pose[..., 2] + u[..., 0]
    return np.stack(
        [
            pose[..., 0] + u[..., 1] * np.cos(heading),
            pose[..., 1] + u[..., 1] * np.sin(heading),
            wrap_angle(heading + u[..., 2]),
        ],
        axis=-1,
    )


def _increments(old: np.ndarray, new: np.ndarray) -> np.ndarray:
    dx = new[..., 0] - old[..., 0]
    dy = new[..., 1] - old[..., 1]
    trans = np.hypot(dx, dy)
    moving = trans > _MIN_TRANSLATION
    rot1 = np.where(moving, wrap_angle(np.arctan2(dy, dx) - old[..., 2]), 0.0)
    rot2 = wrap_angle(new[..., 2] - old[..., 2] - rot1)
    return np.stack([rot1, trans, rot2], axis=-1)


def motion_increments(poses: Any) -> np.ndarray:
    """Odometry increments ``(δrot1, δtrans, δrot2)`` between consecutive poses.

    Parameters
    ----------
    poses : array_like, shape (T, 3)
        Odometry poses ``(x, y, θ)`` as the robot reports them.

    Returns
    -------
    ndarray, shape (T - 1, 3)
        Row t is u_t, the motion from pose t to pose t + 1 (Sec. 5.4 of
        Thrun et al.); a motion shorter than 1 nm is a pure rotation
        (δrot1 = 0).
    """
    p = check_array("poses", poses, shape=(None, 3))
    return _increments(p[:-1], p[1:])


def integrate_odometry(increments: Any, *, start: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Dead reckoning: chain odometry increments from ``start``.

    Parameters
    ----------
    increments : array_like, shape (T - 1, 3)
        Rows ``(δrot1, δtrans, δrot2)`` (e.g. from :func:`motion_increments`).
    start : array_like, shape (3,), default (0, 0, 0)
        Pose at time 0.

    Returns
    -------
    ndarray, shape (T, 3)
        The integrated poses; row 0 is ``start``.
    """
    u = check_array("increments", increments, shape=(None, 3))
    q0 = check_array("start", start, shape=(3,))
    # Headings are a cumulative sum, positions a cumulative sum of steps along
    # the heading of each first rotation: no Python loop over time.
    theta_before = q0[2] + np.concatenate([[0.0], np.cumsum(u[:-1, 0] + u[:-1, 2])])
    heading = theta_before + u[:, 0]
    out = np.empty((u.shape[0] + 1, 3))
    out[0] = q0
    out[1:, 0] = q0[0] + np.cumsum(u[:, 1] * np.cos(heading))
    out[1:, 1] = q0[1] + np.cumsum(u[:, 1] * np.sin(heading))
    out[1:, 2] = q0[2] + np.cumsum(u[:, 0] + u[:, 2])
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def sample_motion(
    pose: Any, u: Any, noise: OdometryNoise, rng: np.random.Generator
) -> np.ndarray:
    """Draw q_t ~ p(q_t | q_{t-1}, u_{t-1}) (Thrun et al., Table 5.6), vectorised.

    Parameters
    ----------
    pose : array_like, shape (3,) or (L, 3)
        Previous poses q_{t-1}, one row per particle.
    u : array_like, shape (3,) or (L, 3)
        Odometry increments ``(δrot1, δtrans, δrot2)`` (one for all, or one
        per particle).
    noise : OdometryNoise
        The model's a1..a4.
    rng : numpy.random.Generator
        Source of the Gaussian draws (three per particle, in the order δrot1,
        δtrans, δrot2).

    Returns
    -------
    ndarray, shape like ``pose`` broadcast with ``u``
        One sampled pose per particle.
    """
    pose = _check_poses("pose", pose)
    u = _check_poses("u", u)
    shape = np.broadcast_shapes(pose.shape, u.shape)
    u_b = np.broadcast_to(u, shape)
    std = np.sqrt(noise.variances(u_b))
    noisy = u_b - std * rng.standard_normal(shape)
    return compose(np.broadcast_to(pose, shape), noisy)


def motion_moments(pose: Any, u: Any, noise: OdometryNoise) -> tuple[np.ndarray, np.ndarray]:
    """Exact mean and covariance of the pose drawn by :func:`sample_motion`.

    With a = θ + δrot1 and independent δ̂rot1 ~ N(δrot1, s1), δ̂trans ~
    N(δtrans, s2), δ̂rot2 ~ N(δrot2, s3) (variances of Table 5.6), the
    Gaussian identities E[cos(a + e)] = cos(a) e^{-s/2},
    E[cos²(a + e)] = (1 + cos(2a) e^{-2s})/2 and Stein's lemma
    E[e g(e)] = s E[g'(e)] give the moments of ``(x', y', θ')`` in closed form
    (θ' not wrapped).  SLAM uses them as a Gaussian motion prior; the tests
    use them to check the sampler.

    Parameters
    ----------
    pose, u : array_like, shape (..., 3)
        Previous poses and increments ``(δrot1, δtrans, δrot2)``, broadcast.
    noise : OdometryNoise
        The model's a1..a4.

    Returns
    -------
    mean : ndarray, shape (..., 3)
    cov : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(pose, dtype=float)
    u = np.asarray(u, dtype=float)
    q, u = np.broadcast_arrays(q, u)
    var = noise.variances(u)
    s1, s2, s3 = var[..., 0], var[..., 1], var[..., 2]
    a = q[..., 2] + u[..., 0]
    mt = u[..., 1]
    et2 = mt**2 + s2  # E[δ̂trans²]
    damp1, damp2 = np.exp(-s1 / 2), np.exp(-2 * s1)
    ec, es = np.cos(a) * damp1, np.sin(a) * damp1
    ecc = 0.5 * (1 + np.cos(2 * a) * damp2)
    ess = 0.5 * (1 - np.cos(2 * a) * damp2)
    ecs = 0.5 * np.sin(2 * a) * damp2
    mean = np.stack(
        [q[..., 0] + mt * ec, q[..., 1] + mt * es, q[..., 2] + u[..., 0] + u[..., 2]], axis=-1
    )
    cov = np.empty((*q.shape[:-1], 3, 3))
    cov[..., 0, 0] = et2 * ecc - (mt * ec) ** 2
    cov[..., 1, 1] = et2 * ess - (mt * es) ** 2
    cov[..., 0, 1] = cov[..., 1, 0] = et2 * ecs - mt**2 * ec * es
    # Cov(δ̂trans cos φ, e1 + e3) = E[δ̂trans] E[e1 cos(a + e1)] = −δtrans s1 sin(a) e^{-s1/2}.
    cov[..., 0, 2] = cov[..., 2, 0] = -mt * s1 * es
    cov[..., 1, 2] = cov[..., 2, 1] = mt * s1 * ec
    cov[..., 2, 2] = s1 + s3
    return mean, cov


def simulate_odometry(
    poses: Any,
    *,
    noise: OdometryNoise | None = None,
    seed: Any = None,
    start: Any = None,
) -> np.ndarray:
    """Odometry poses a robot would report while driving along ``poses``.

    The true increments between consecutive poses (:func:`motion_increments`)
    are perturbed by the odometry motion model's noise and integrated (dead
    reckoning), so the error grows along the run.

    Parameters
    ----------
    poses : array_like, shape (T, 3)
        True poses q_{1:T}.
    noise : OdometryNoise, optional
        Noise of the odometer (default ``OdometryNoise()``).
    seed : int, numpy.random.Generator or None
        Source of randomness.
    start : array_like, shape (3,), optional
        Odometry pose reported at time 0 (the odometry frame's placement).
        Default: the true first pose, so odometry and map frames coincide at
        time 0.

    Returns
    -------
    ndarray, shape (T, 3)
        The reported odometry poses.

    Examples
    --------
    >>> truth = np.array([[0, 0, 0], [1, 0, 0], [1, 1, np.pi / 2]], dtype=float)
    >>> simulate_odometry(truth, noise=OdometryNoise.none()).round(12)[-1]
    array([1.        , 1.        , 1.57079633])
    """
    p = check_array("poses", poses, shape=(None, 3))
    if p.shape[0] < 1:
        fail("poses", "at least one pose", p)
    noise = OdometryNoise() if noise is None else noise
    rng = check_rng(seed)
    q0 = p[0] if start is None else check_array("start", start, shape=(3,))
    if p.shape[0] == 1:
        return q0[None, :].copy()
    u = motion_increments(p)
    noisy = u - np.sqrt(noise.variances(u)) * rng.standard_normal(u.shape)
    return integrate_odometry(noisy, start=q0)


def simulate_run(
    truth: Any,
    grid: Any,
    poses: Any,
    *,
    scanner: Any = None,
    noise: OdometryNoise | None = None,
    seed: Any = None,
) -> tuple[list[Any], np.ndarray]:
    """Simulate laser scans and drifting odometry along a trajectory.

    Parameters
    ----------
    truth : array_like, shape (ny, nx)
        Binary obstacle map x (1 = obstacle).
    grid : Grid
        The grid of ``truth``.
    poses : array_like, shape (T, 3)
        True poses of the robot (the laser's poses).
    scanner : seethrough.laser.Scanner, optional
        Laser configuration (default ``Scanner()``).
    noise : OdometryNoise, optional
        Odometer noise (default ``OdometryNoise()``).
    seed : int, numpy.random.Generator or None
        One seed for both the scans and the odometry (split into two
        independent streams).

    Returns
    -------
    scans : list of seethrough.laser.LaserScan
        One scan per pose, from :func:`seethrough.laser.simulate_scans`.
    odometry : ndarray, shape (T, 3)
        Odometry poses (frame placed at the true first pose), as input to
        :func:`seethrough.slam.run_slam`.
    """
    from seethrough.laser import simulate_scans

    p = check_array("poses", poses, shape=(None, 3))
    rng = check_rng(seed)
    scan_rng, odo_rng = rng.spawn(2)
    scans = simulate_scans(truth, grid, p, scanner=scanner, seed=scan_rng)
    odometry = simulate_odometry(p, noise=noise, seed=odo_rng)
    return list(scans), odometry
