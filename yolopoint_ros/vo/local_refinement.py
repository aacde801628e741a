"""Mono VO's local refinement: the current pose and the map points it sees, jointly, on their robust reprojection
errors in the current view and in fixed past views (which hold the gauge and the scale); Levenberg-Marquardt with the
points eliminated by the Schur complement (a 3×3 block per point, a 6×6 reduced system)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from yolopoint_ros.geometry import skew

# The cost of an observation behind its camera: that of an error 1000 Cauchy scales long.
_BEHIND_COST = float(np.log1p(1e6))


def refine_pose_and_points(P_cur: np.ndarray, points: np.ndarray, x_cur: np.ndarray,
                           views: Sequence[tuple[np.ndarray, np.ndarray]], sigma: float, iterations: int = 3
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(P_cur, points) lowering the robust cost, the sum of log(1 + (error / sigma)²) over the observations.

    P_cur: 3×4 cam_from_map of the current frame; points: N×3 in the map frame, seen at x_cur (N×2 normalised);
    views: fixed past observations of the same points, each (cam_from_map N×3×4 or 3×4, x N×2; NaN rows: not seen
    there); sigma: the Cauchy scale in normalised units. A step is taken only where it lowers the cost.
    """
    views = [(np.broadcast_to(P, (len(points), 3, 4)), x) for P, x in views]
    R, t, X = P_cur[:, :3], P_cur[:, 3], points.copy()
    terms = _linearize(R, t, X, x_cur, views, sigma)
    damping = 1e-4
    for _ in range(iterations):
        cost, H_cc, g_c, H_pp, g_p, H_cp = terms
        H_cc = H_cc + damping * np.diag(np.diag(H_cc)) + 1e-12 * np.eye(6)
        H_pp = H_pp + damping * H_pp * np.eye(3) + 1e-12 * np.eye(3)
        H_pp_inv = np.linalg.inv(H_pp)
        H_cp_pp_inv = H_cp @ H_pp_inv  # N×6×3
        reduced = H_cc - np.einsum("nij,nkj->ik", H_cp_pp_inv, H_cp)
        delta_c = np.linalg.solve(reduced, -(g_c - np.einsum("nij,nj->i", H_cp_pp_inv, g_p)))
        delta_p = -np.einsum("nij,nj->ni", H_pp_inv, g_p + np.einsum("nji,j->ni", H_cp, delta_c))
        turn = cv2.Rodrigues(delta_c[:3].reshape(3, 1))[0]
        R_new, t_new, X_new = turn @ R, turn @ t + delta_c[3:], X + delta_p
        new = _linearize(R_new, t_new, X_new, x_cur, views, sigma)
        if new[0] < cost:
            R, t, X, terms, damping = R_new, t_new, X_new, new, damping * 0.1
        else:
            damping *= 10.0
    return np.hstack([R, t.reshape(3, 1)]), X


def _projection(in_cam: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (N×2, projection minus x) of camera-frame points and the projection's N×2×3 Jacobian."""
    inverse_depth = 1.0 / in_cam[:, 2]
    projected = in_cam[:, :2] * inverse_depth[:, None]
    jacobian = np.zeros((len(in_cam), 2, 3))
    jacobian[:, 0, 0] = jacobian[:, 1, 1] = inverse_depth
    jacobian[:, :, 2] = -projected * inverse_depth[:, None]
    return projected - x, jacobian


def _linearize(R: np.ndarray, t: np.ndarray, X: np.ndarray, x_cur: np.ndarray,
               views: list[tuple[np.ndarray, np.ndarray]], sigma: float):
    """(cost, H_cc 6×6, g_c 6, H_pp N×3×3, g_p N×3, H_cp N×6×3) of the reweighted Gauss-Newton system: pose
    perturbation (rotation vector, translation) applied on the left of cam_from_map, point perturbations added.
    An observation behind its camera costs as much as a far outlier and adds nothing to the system."""
    in_cam = X @ R.T + t
    residual, d_projection = _projection(in_cam, x_cur)
    d_pose = np.concatenate([-d_projection @ skew(in_cam), d_projection], axis=2)  # N×2×6
    observations = [(residual, d_projection @ R, np.ones(len(X), bool), in_cam[:, 2] > 0, d_pose)]
    for P, x in views:
        in_view = np.einsum("nij,nj->ni", P[:, :, :3], X) + P[:, :, 3]
        residual, d_projection = _projection(in_view, np.nan_to_num(x))
        observations.append((residual, np.einsum("nij,njk->nik", d_projection, P[:, :, :3]), np.isfinite(x[:, 0]),
                             in_view[:, 2] > 0, None))
    cost = 0.0
    H_cc, g_c = np.zeros((6, 6)), np.zeros(6)
    H_pp, g_p, H_cp = np.zeros((len(X), 3, 3)), np.zeros((len(X), 3)), np.zeros((len(X), 6, 3))
    for residual, d_point, observed, in_front, d_pose in observations:
        valid = observed & in_front
        residual = np.where(valid[:, None], residual, 0.0)
        squared = np.sum(residual**2, axis=1) / sigma**2
        cost += float(np.sum(np.log1p(squared))) + float(np.sum(observed & ~in_front)) * _BEHIND_COST
        weight = np.where(valid, 1.0 / (1.0 + squared), 0.0)[:, None, None]
        d_point = np.where(valid[:, None, None], d_point, 0.0)
        H_pp += np.einsum("nki,nkj->nij", d_point * weight, d_point)
        g_p += np.einsum("nki,nk->ni", d_point * weight, residual)
        if d_pose is not None:
            d_pose = np.where(valid[:, None, None], d_pose, 0.0)
            H_cc += np.einsum("nki,nkj->ij", d_pose * weight, d_pose)
            g_c += np.einsum("nki,nk->i", d_pose * weight, residual)
            H_cp += np.einsum("nki,nkj->nij", d_pose * weight, d_point)
    return cost, H_cc, g_c, H_pp, g_p, H_cp
