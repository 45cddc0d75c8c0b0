"""Null-Space-based Behavioral composition of prioritised task velocities (paper eq. 9).

``u = u_1 + N_1 u_2 + N_12 u_3 + ...`` where ``u_k`` is task ``k``'s own CLIK velocity and
``N_1..k = I - J_1..k^+ J_1..k`` projects onto the null space of the Jacobians of tasks ``1..k``
stacked (built task by task, so that each lies inside the one before: :func:`compose`). Every projector is an orthogonal projector (norm at most 1), so ``|u| <= sum |u_k|``: the
composition is bounded whatever the geometry.

Singularity robustness: collinear or coincident neighbours make a stacked Jacobian rank-deficient,
and a plain ``J^T (J J^T)^-1`` would blow up. :func:`pinv` is an SVD-based pseudo-inverse with an
*absolute* rank tolerance: singular values ``<= rank_tol`` are treated as zero. It is chosen over a
damped (Levenberg-Marquardt) inverse because a damped inverse is never exact: it would spoil the
paper's guarantee that the highest-priority task is fulfilled exactly, and its projector is not
idempotent. The price is that the projector jumps where the rank changes, which a bounded
composition tolerates. Task Jacobians are unit rows or the identity (dimensionless, singular
values of order 1), so an absolute tolerance is well defined.

Underflow (tiny components flushed toward zero) is harmless for these projectors and is not
reported; overflow and invalid operations still are.

This module is the readable reference, for any number of tasks of any dimension; the fleet's
vectorised fast path (:mod:`control.fleet`) specialises it to the supervisor's task sets.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


@np.errstate(under="ignore")
def pinv(jacobian: np.ndarray, rank_tol: float) -> np.ndarray:
    """Moore-Penrose pseudo-inverse by SVD, singular values ``<= rank_tol`` dropped.

    Parameters
    ----------
    jacobian:
        ``(m, l)`` task Jacobian (dimensionless for the flocking tasks).
    rank_tol:
        Absolute rank tolerance on the singular values.

    Returns
    -------
    ``(l, m)`` pseudo-inverse; all zeros when every singular value is below the tolerance.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    m, l = jacobian.shape
    if m == 0:
        return np.zeros((l, 0))
    u, s, vt = np.linalg.svd(jacobian, full_matrices=False)
    keep = s > rank_tol
    return (vt[keep].T / s[keep]) @ u[:, keep].T


@np.errstate(under="ignore")
def null_space_projector(jacobian: np.ndarray, rank_tol: float) -> np.ndarray:
    """``N = I - J^+ J``, the orthogonal projector onto the null space of ``J``.

    Parameters
    ----------
    jacobian:
        ``(m, l)`` Jacobian, possibly several tasks' Jacobians stacked (``m`` may be 0, giving
        the identity).
    rank_tol:
        Absolute rank tolerance of :func:`pinv`.

    Returns
    -------
    ``(l, l)`` symmetric idempotent matrix with ``J N = 0`` (to rounding, for the rank kept).
    """
    jacobian = np.asarray(jacobian, dtype=float)
    l = jacobian.shape[1]
    if jacobian.shape[0] == 0:
        return np.eye(l)
    # I - J^+ J = I - V_r V_r^T (V_r: right singular vectors kept): the same matrix, computed
    # without dividing by small singular values.
    _, s, vt = np.linalg.svd(jacobian, full_matrices=False)
    kept = vt[s > rank_tol]
    return np.eye(l) - kept.T @ kept


@np.errstate(under="ignore")
def compose(
    jacobians: Sequence[np.ndarray],
    velocities: Sequence[np.ndarray],
    *,
    dim: int,
    rank_tol: float,
) -> np.ndarray:
    """Compose prioritised task velocities: ``u = u_1 + N_1 u_2 + N_12 u_3 + ...``.

    Parameters
    ----------
    jacobians:
        Task Jacobians in priority order (index 0 highest), each ``(m_k, l)``.
    velocities:
        Each task's own CLIK velocity ``u_k = J_k^+ (dsigma_k,d + lambda_k sigma~_k)``, ``(l,)``,
        world frame, m/s.
    dim:
        Dimension ``l`` of the space (2 or 3).
    rank_tol:
        Absolute rank tolerance on each task's Jacobian restricted to the null space of the tasks
        above it (``J_k N_1..k-1``): directions it adds with singular value ``<= rank_tol`` are
        dropped.

    Returns
    -------
    ``(l,)`` composed velocity, m/s; zeros when there is no task.

    The projectors are nested by construction: ``N_1..k = N_1..k-1 - (J_k N_1..k-1)^+ (J_k
    N_1..k-1)``, the null space of the stacked Jacobians wherever no direction is dropped, and
    always inside ``N_1..k-1``. So the highest-priority task is exact to rounding, ``J_1 u = J_1
    u_1``, even where a lower task is nearly parallel to it. (Truncating the stacked Jacobian's SVD
    instead would tilt ``N_12`` off ``N_1`` by up to ``rank_tol``: a leak into task 1.) This is the
    fleet's orthonormal basis (:mod:`control.fleet`) for any task dimension.
    """
    if len(jacobians) != len(velocities):
        raise ValueError(f"{len(jacobians)} Jacobians but {len(velocities)} task velocities")
    u = np.zeros(dim)
    basis = np.zeros((0, dim))  # orthonormal rows spanning the tasks above
    for jacobian, velocity in zip(jacobians, velocities, strict=True):
        velocity = np.asarray(velocity, dtype=float)
        u = u + velocity - basis.T @ (basis @ velocity)
        jacobian = np.asarray(jacobian, dtype=float)
        residual = jacobian - (jacobian @ basis.T) @ basis
        if residual.shape[0]:
            _, s, vt = np.linalg.svd(residual, full_matrices=False)
            basis = np.vstack([basis, vt[s > rank_tol]])
    return u
