"""Two-view geometry of mono VO: triangulation, and the initialiser that picks an essential matrix or a
homography (as ORB-SLAM's does) and accepts a motion only with enough parallax."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.geometry import pose_from_projection, skew
from yolopoint_ros.vo.config import VOConfig

_ESSENTIAL_METHODS = {"ransac": cv2.RANSAC, "usac": cv2.USAC_MAGSAC}
# ORB-SLAM's model scores: chi-square at 95 % for 1 (a point-to-line distance) and 2 (a point transfer) dofs.
_CHI2_LINE = 3.841
_CHI2_POINT = 5.991
# A homography explaining this share of the score or more means a plane or no parallax (ORB-SLAM: 0.40–0.45).
_HOMOGRAPHY_SCORE_RATIO = 0.45
# A pure rotation scoring this share of the homography's score means there is no translation to initialise from.
_ROTATION_SCORE_RATIO = 0.9
# The best motion hypothesis must triangulate this many times more good points than the second best.
_AMBIGUITY_RATIO = 0.75
# The essential motion is refined on the points it triangulates, which are then found again, this many times.
_REFINEMENT_ROUNDS = 2
# [e_k]x of the three axes: the rotation's generators.
_AXIS_SKEWS = tuple(skew(axis) for axis in np.eye(3))


@dataclass(frozen=True)
class TwoViewInit:
    """An initial motion: T_ref_cur (pose of the current camera in the reference camera frame, translation of
    unit length), the model it came from, and what it was accepted on: the good points and their parallax."""

    T_ref_cur: np.ndarray
    model: str  # 'essential' or 'homography'
    num_points: int
    parallax_deg: float


def normalized(keypoints_px: np.ndarray, camera: Camera) -> np.ndarray:
    """N×2 pixels -> N×2 normalised image coordinates (x/z, y/z)."""
    return np.stack([(keypoints_px[:, 0] - camera.cx) / camera.fx, (keypoints_px[:, 1] - camera.cy) / camera.fy],
                    axis=1).astype(np.float64)


def triangulate(P_a: np.ndarray, P_b: np.ndarray, x_a: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """N×3 world points from two views by linear triangulation (the DLT rows, solved in least squares for the
    inhomogeneous point). P_a, P_b: 3×4 or N×3×4 cam_from_world [R|t]; x_a, x_b: N×2 normalised coordinates.
    Points without a solution (parallel rays) come back non-finite."""
    P_a, P_b = np.broadcast_to(P_a, (len(x_a), 3, 4)), np.broadcast_to(P_b, (len(x_b), 3, 4))
    rows = [x_a[:, :1] * P_a[:, 2] - P_a[:, 0], x_a[:, 1:] * P_a[:, 2] - P_a[:, 1],
            x_b[:, :1] * P_b[:, 2] - P_b[:, 0], x_b[:, 1:] * P_b[:, 2] - P_b[:, 1]]
    A = np.stack(rows, axis=1)
    normal = np.einsum("nki,nkj->nij", A[:, :, :3], A[:, :, :3])
    right = -np.einsum("nki,nk->ni", A[:, :, :3], A[:, :, 3])
    singular = np.abs(np.linalg.det(normal)) < 1e-15
    normal[singular] = np.eye(3)
    points = np.linalg.solve(normal, right[:, :, None])[:, :, 0]
    points[singular] = np.nan
    return points


def check_points(points: np.ndarray, P_a: np.ndarray, P_b: np.ndarray, x_a: np.ndarray, x_b: np.ndarray,
                 max_error_px: float, fx: float) -> tuple[np.ndarray, np.ndarray]:
    """(good, parallax_deg) per point: finite, in front of both cameras, reprojected within max_error_px in both."""
    good = np.isfinite(points).all(axis=1)
    centres = []
    for P, x in ((P_a, x_a), (P_b, x_b)):
        P = np.broadcast_to(P, (len(points), 3, 4))
        in_cam = np.einsum("nij,nj->ni", P[:, :, :3], np.nan_to_num(points)) + P[:, :, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            error_px = np.linalg.norm(in_cam[:, :2] / in_cam[:, 2:] - x, axis=1) * fx
        good &= (in_cam[:, 2] > 0) & (error_px <= max_error_px)
        centres.append(-np.einsum("nji,nj->ni", P[:, :, :3], P[:, :, 3]))  # -R^T t
    rays = [np.nan_to_num(points) - centre for centre in centres]
    cosine = np.einsum("ni,ni->n", *rays) / np.maximum(np.linalg.norm(rays[0], axis=1)
                                                       * np.linalg.norm(rays[1], axis=1), 1e-12)
    return good, np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def initialize_two_view(keypoints_ref_px: np.ndarray, keypoints_cur_px: np.ndarray, camera: Camera,
                        config: VOConfig, min_parallax_deg: float | None = None,
                        inlier_support: bool = False) -> TwoViewInit | None:
    """The motion between a reference frame and the current one from their matches, or None when the two
    views do not fix it: too few matches, too little parallax (a standstill, a pure rotation), or two motions
    that explain the matches about equally well (a plane seen from too close a viewpoint).

    min_parallax_deg: the parallax test's bound (default config.mono_min_parallax_deg; 0: no test).
    inlier_support: count only the model's RANSAC inliers as good points, as ORB-SLAM's CheckRT does; for a
    motion that nothing else checks (an initialisation; the map checks the two-view step of each frame)."""
    min_points = config.mono_init_min_points
    if len(keypoints_ref_px) < max(min_points, 8):
        return None
    ref = np.ascontiguousarray(keypoints_ref_px, np.float64)
    cur = np.ascontiguousarray(keypoints_cur_px, np.float64)
    sigma = config.essential_threshold_px
    try:
        H, h_mask = cv2.findHomography(ref, cur, cv2.RANSAC, np.sqrt(_CHI2_POINT) * sigma)
        E, e_mask = cv2.findEssentialMat(ref, cur, camera.K, _ESSENTIAL_METHODS[config.essential_method],
                                         config.essential_confidence, sigma)
    except cv2.error:
        return None
    if H is None or E is None or E.shape != (3, 3):
        return None
    h_inliers = h_mask.reshape(-1) > 0
    score_h = _homography_score(H, ref, cur, sigma)
    score_e = _essential_score(E, camera.K, ref, cur, sigma)
    # A rotation alone explaining the matches about as well as the homography (a rotation is one): no baseline
    # yet, as in a pure rotation or a standstill.
    K_inv = np.linalg.inv(camera.K)
    rotation = _fit_rotation(normalized(ref[h_inliers], camera), normalized(cur[h_inliers], camera))
    if _homography_score(camera.K @ rotation @ K_inv, ref, cur, sigma) > _ROTATION_SCORE_RATIO * score_h:
        return None
    model = "homography" if score_h / max(score_h + score_e, 1e-12) > _HOMOGRAPHY_SCORE_RATIO else "essential"
    if model == "homography":
        _, rotations, translations, _ = cv2.decomposeHomographyMat(H, camera.K)
        motions = list(zip(rotations, translations, strict=True))
        inliers = h_inliers
    else:
        R_a, R_b, t = cv2.decomposeEssentialMat(E)
        motions = [(R, s * t) for R in (R_a, R_b) for s in (1.0, -1.0)]
        inliers = e_mask.reshape(-1) > 0
    x_ref, x_cur = normalized(ref, camera), normalized(cur, camera)
    P_ref = np.hstack([np.eye(3), np.zeros((3, 1))])
    hypotheses = [np.hstack([R, t.reshape(3, 1) / np.linalg.norm(t)]) for R, t in motions
                  if np.linalg.norm(t) >= 1e-9]
    if not hypotheses:
        return None
    # Every hypothesis's points in one call: N matches per hypothesis, one after the other.
    count = len(x_ref)
    P_all = np.repeat(np.stack(hypotheses), count, axis=0)
    x_ref_all, x_cur_all = np.tile(x_ref, (len(hypotheses), 1)), np.tile(x_cur, (len(hypotheses), 1))
    good_all, parallax_all = check_points(triangulate(P_ref, P_all, x_ref_all, x_cur_all), P_ref, P_all, x_ref_all,
                                          x_cur_all, 2.0 * sigma, camera.fx)
    # With inlier_support a match that the model rejects is no support for a motion (urban seed 51, a
    # re-initialisation: 53 of 98 matches triangulated within 2 px for a motion 5° off, its essential matrix
    # having 40 inliers, 23 of them true correspondences).
    if not inlier_support:
        inliers = np.ones(count, bool)
    good_all = good_all.reshape(-1, count) & inliers
    parallax_all = parallax_all.reshape(-1, count)
    num_good = good_all.sum(axis=1)
    best, *others = np.argsort(-num_good, kind="stable")
    P_cur, good, parallax = hypotheses[best], good_all[best], parallax_all[best]
    if num_good[best] < min_points or (others and num_good[others[0]] > _AMBIGUITY_RATIO * num_good[best]):
        return None
    if model == "essential":
        # RANSAC's best minimal sample leaves the rotation up to a degree off on a short forward baseline: refine
        # the motion on the matches it triangulates (in front of both cameras, within 2 sigma), then triangulate
        # again, twice. Refined on every match instead, the mismatches that triangulate behind the cameras (13 % of
        # a `highway` frame pair's matches, most of them low in the image, on the road) pulled the rotation towards
        # none: the steps under-turned by 20-50 % of the true turn (docs/experiments.md, "Mono: the two-view steps
        # under-turned").
        for _ in range(_REFINEMENT_ROUNDS):
            P_cur = refine_essential_motion(P_cur, x_ref[good], x_cur[good], sigma / camera.fx)
            points = triangulate(P_ref, P_cur, x_ref, x_cur)
            good, parallax = check_points(points, P_ref, P_cur, x_ref, x_cur, 2.0 * sigma, camera.fx)
            good &= inliers
            if good.sum() < min_points:
                return None
    # ORB-SLAM's test: the min_points-th largest parallax of the good points is large enough.
    parallax_deg = float(np.sort(parallax[good])[::-1][min_points - 1])
    if parallax_deg < (config.mono_min_parallax_deg if min_parallax_deg is None else min_parallax_deg):
        return None
    return TwoViewInit(pose_from_projection(P_cur), model, int(good.sum()), parallax_deg)


def refine_essential_motion(P_cur: np.ndarray, x_ref: np.ndarray, x_cur: np.ndarray, sigma: float,
                            iterations: int = 10) -> np.ndarray:
    """The motion [R|t] (|t| = 1) minimising the robust (Cauchy, scale sigma, normalised units) Sampson error of
    the matches x_ref -> x_cur (N×2 normalised), from P_cur by Levenberg-Marquardt on the reweighted least
    squares with the analytic Jacobian (sampson_errors); 5 dofs (t stays on the sphere). A step is taken only
    where it lowers the cost, the sum of log(1 + (error / sigma)²): undamped Gauss-Newton from the previous
    step's motion, ~2 px off, ended 2° away at a higher cost (tried on highway seed 2)."""
    R, t = P_cur[:, :3], P_cur[:, 3] / np.linalg.norm(P_cur[:, 3])
    h_ref, h_cur = np.c_[x_ref, np.ones(len(x_ref))], np.c_[x_cur, np.ones(len(x_cur))]

    def cost(residual: np.ndarray) -> float:
        return float(np.sum(np.log1p((residual / sigma) ** 2)))

    outer = _outer(h_ref, h_cur)
    parts = _sampson_parts(R, t, h_ref, h_cur)
    current, damping = cost(parts[0]), 1e-4
    system = None  # the reweighted normal equations at (R, t); kept while a step is refused, only damping changes
    for _ in range(iterations):
        if system is None:
            residual, jacobian = parts[0], _sampson_jacobian(R, t, h_ref, h_cur, outer, parts)
            weight = 1.0 / (1.0 + (residual / sigma) ** 2)
            system = jacobian.T @ (jacobian * weight[:, None]), -jacobian.T @ (residual * weight)
        normal, gradient = system
        delta = np.linalg.solve(normal + damping * np.diag(np.diag(normal)) + 1e-12 * np.eye(5), gradient)
        R_new, t_new = moved_motion(R, t, delta)
        parts_new = _sampson_parts(R_new, t_new, h_ref, h_cur)
        new = cost(parts_new[0])
        if new < current:
            R, t, parts, current, damping, system = R_new, t_new, parts_new, new, damping * 0.1, None
        else:
            damping *= 10.0
        if np.linalg.norm(delta) < 1e-10:
            break
    return np.hstack([R, t.reshape(3, 1)])


def moved_motion(R: np.ndarray, t: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) moved by delta: a rotation vector delta[:3] applied on the left, and t (unit) moved by delta[3:]
    along the two tangent directions of the sphere at t (the rows of _tangent(t)), then normalised."""
    t_new = t + delta[3:] @ _tangent(t)
    return cv2.Rodrigues(np.asarray(delta[:3], np.float64))[0] @ R, t_new / np.linalg.norm(t_new)


def sampson_errors(R: np.ndarray, t: np.ndarray, h_ref: np.ndarray, h_cur: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The signed Sampson errors of E = [t]x R for the N×3 homogeneous normalised matches h_ref -> h_cur, and
    their N×5 Jacobian with respect to moved_motion's delta at 0."""
    parts = _sampson_parts(R, t, h_ref, h_cur)
    return parts[0], _sampson_jacobian(R, t, h_ref, h_cur, _outer(h_ref, h_cur), parts)


def _outer(h_ref: np.ndarray, h_cur: np.ndarray) -> np.ndarray:
    """N×3×3 h_cur h_refᵀ per match: the derivative of the algebraic error x_curᵀ E x_ref by E."""
    return h_cur[:, :, None] * h_ref[:, None, :]


def _sampson_parts(R: np.ndarray, t: np.ndarray, h_ref: np.ndarray, h_cur: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Sampson errors, epipolar lines E x_ref in the current image, Eᵀ x_cur in the reference one, the errors'
    denominators) of E = [t]x R: the cost needs the first, the Jacobian all four."""
    E = skew(t) @ R
    line_cur, line_ref = h_ref @ E.T, h_cur @ E
    algebraic = np.sum(h_cur * line_cur, axis=1)
    norm = np.sqrt(line_cur[:, 0] ** 2 + line_cur[:, 1] ** 2 + line_ref[:, 0] ** 2 + line_ref[:, 1] ** 2)
    return algebraic / norm, line_cur, line_ref, norm


def _sampson_jacobian(R: np.ndarray, t: np.ndarray, h_ref: np.ndarray, h_cur: np.ndarray, outer: np.ndarray,
                      parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """N×5: the Sampson errors' Jacobian (_sampson_parts at R, t) with respect to moved_motion's delta at 0."""
    residual, line_cur, line_ref, norm = parts
    # d(residual)/dE per match (N×3×3), then through dE per dof: [t]x [e_k]x R for the rotation, [b_k]x R for
    # the tangent directions b_k of t.
    in_image = np.array([1.0, 1.0, 0.0])
    d_norm = ((line_cur * in_image)[:, :, None] * h_ref[:, None, :]
              + h_cur[:, :, None] * (line_ref * in_image)[:, None, :])  # norm · d(norm)/dE
    d_residual = (outer - (residual / norm)[:, None, None] * d_norm)
    d_residual /= norm[:, None, None]
    t_cross = skew(t)
    generators = np.stack([t_cross @ axis @ R for axis in _AXIS_SKEWS]
                          + [skew(direction) @ R for direction in _tangent(t)])
    return d_residual.reshape(-1, 9) @ generators.reshape(5, 9).T


def _tangent(t: np.ndarray) -> np.ndarray:
    """2×3: an orthonormal basis of the plane perpendicular to the unit vector t."""
    return np.linalg.svd(t.reshape(1, 3))[2][1:]


def _fit_rotation(x_a: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """The rotation R best turning the rays of x_a onto those of x_b (N×2 normalised), x_b ~ R x_a (Kabsch)."""
    rays_a, rays_b = (np.c_[x, np.ones(len(x))] for x in (x_a, x_b))
    rays_a /= np.linalg.norm(rays_a, axis=1, keepdims=True)
    rays_b /= np.linalg.norm(rays_b, axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(rays_b.T @ rays_a)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def _homography_score(H: np.ndarray, ref: np.ndarray, cur: np.ndarray, sigma: float) -> float:
    """ORB-SLAM's CheckHomography: symmetric transfer errors, each truncated at the chi-square bound."""
    score = 0.0
    for M, a, b in ((H, ref, cur), (np.linalg.inv(H), cur, ref)):
        transferred = cv2.perspectiveTransform(a.reshape(-1, 1, 2), M).reshape(-1, 2)
        chi2 = np.sum((transferred - b) ** 2, axis=1) / sigma**2
        score += float(np.sum(np.where(chi2 < _CHI2_POINT, _CHI2_POINT - chi2, 0.0)))
    return score


def _essential_score(E: np.ndarray, K: np.ndarray, ref: np.ndarray, cur: np.ndarray, sigma: float) -> float:
    """ORB-SLAM's CheckFundamental: point-to-epipolar-line distances in both images, scored like the homography's."""
    K_inv = np.linalg.inv(K)
    F = K_inv.T @ E @ K_inv
    score = 0.0
    for M, a, b in ((F, ref, cur), (F.T, cur, ref)):
        a_h, b_h = np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))]
        lines = a_h @ M.T
        chi2 = np.sum(b_h * lines, axis=1) ** 2 / np.maximum(lines[:, 0] ** 2 + lines[:, 1] ** 2, 1e-12) / sigma**2
        score += float(np.sum(np.where(chi2 < _CHI2_LINE, _CHI2_POINT - chi2, 0.0)))
    return score
