"""Motion estimation on synthetic correspondences: stereo triangulation + PnP, the mono two-view initialisation,
covariance; stereo PnP's steps on real synthetic `urban` frames through the bundled model."""

import cv2
import numpy as np
import pytest
from synthetic_world import render

from yolopoint_ros.camera import Camera
from yolopoint_ros.geometry import invert_transform
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.local_refinement import refine_pose_and_points
from yolopoint_ros.vo.motion import (
    estimate_pnp,
    lost_step_covariance,
    step_covariance,
    transform_from_rvec,
)
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.stereo import refine_disparities, stereo_candidates, triangulate_rectified
from yolopoint_ros.vo.two_view import (
    initialize_two_view,
    moved_motion,
    normalized,
    refine_essential_motion,
    sampson_errors,
)
from yolopoint_ros.vo.types import TrackingState

CAMERA = Camera(fx=718.856, fy=718.856, cx=607.1928, cy=185.2157, width=1241, height=376, baseline_m=0.537)


def known_step() -> np.ndarray:
    """T_prev_cam: 1 m forward, a little sideways and up, 2° yaw and a slight pitch."""
    return transform_from_rvec(np.array([0.005, np.deg2rad(2.0), 0.0]), np.array([0.08, -0.02, 1.0]))


def visible_points(rng: np.random.Generator, count: int, T_prev_cam: np.ndarray) -> np.ndarray:
    """Points in the previous camera frame that project inside the image in both frames."""
    points = np.column_stack([rng.uniform(-15, 15, 4 * count), rng.uniform(-3, 2, 4 * count),
                              rng.uniform(4, 50, 4 * count)])
    points_cur = transform_points(invert_transform(T_prev_cam), points)
    uv_prev, uv_cur = CAMERA.project(points), CAMERA.project(points_cur)
    inside = ((uv_prev >= 0) & (uv_prev < [CAMERA.width, CAMERA.height])).all(1) & \
             ((uv_cur >= 0) & (uv_cur < [CAMERA.width, CAMERA.height])).all(1) & (points_cur[:, 2] > 1)
    return points[inside][:count]


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) of T_true⁻¹ T_est."""
    delta = invert_transform(T_true) @ T_est
    angle = np.rad2deg(np.linalg.norm(cv2.Rodrigues(delta[:3, :3])[0]))
    return float(np.linalg.norm(delta[:3, 3])), float(angle)


def test_triangulation_recovers_depth_of_exact_stereo_projections():
    rng = np.random.default_rng(0)
    points = visible_points(rng, 200, np.eye(4))
    left = CAMERA.project(points)
    right = CAMERA.project(points - [CAMERA.baseline_m, 0, 0])
    points_cam = triangulate_rectified(CAMERA, left, left[:, 0] - right[:, 0])
    np.testing.assert_allclose(points_cam, points, rtol=1e-9, atol=1e-9)


def test_stereo_candidates_enforce_rows_and_disparity_range():
    config = VOConfig(epipolar_tolerance_px=1.0, min_disparity_px=2.0, max_disparity_px=50.0)
    left = np.array([[100.0, 50.0]])
    right = np.array([[90.0, 50.9], [90.0, 51.2], [99.0, 50.0], [40.0, 50.0], [50.0, 50.0], [101.0, 50.0]])
    index_left, index_right = stereo_candidates(left, right, config)
    assert index_left.tolist() == [0, 0] and sorted(index_right.tolist()) == [0, 4]


def reference_disparities(left: np.ndarray, right: np.ndarray, keypoints_left: np.ndarray,
                          keypoints_right: np.ndarray, r: int, s: int) -> np.ndarray:
    """refine_disparities' definition, one pair and one offset at a time (NaN: invalid)."""
    disparities = []
    for (u_l, v), (u_r, _) in zip(np.rint(keypoints_left).astype(int), np.rint(keypoints_right).astype(int),
                                  strict=True):
        if v - r < 0 or v + r >= left.shape[0] or u_l - r < 0 or u_l + r >= left.shape[1] or u_r - s - r < 0 \
                or u_r + s + r >= left.shape[1]:
            disparities.append(np.nan)
            continue
        patch = left[v - r:v + r + 1, u_l - r:u_l + r + 1].astype(np.float64)
        costs = [np.abs(patch - patch.mean() - (window - window.mean())).sum() for window in
                 (right[v - r:v + r + 1, u_r + k - r:u_r + k + r + 1].astype(np.float64) for k in range(-s, s + 1))]
        best = int(np.argmin(costs))
        if best in (0, 2 * s):
            disparities.append(np.nan)
            continue
        curvature = costs[best - 1] - 2 * costs[best] + costs[best + 1]
        delta = 0.5 * (costs[best - 1] - costs[best + 1]) / curvature if curvature > 0 else 0.0
        disparities.append(u_l - (u_r + best - s + np.clip(delta, -0.5, 0.5)))
    return np.array(disparities)


def test_refine_disparities_follows_its_definition_and_finds_a_known_shift():
    rng = np.random.default_rng(3)
    left = cv2.GaussianBlur(rng.integers(0, 256, (120, 400), dtype=np.uint8), (5, 5), 1.5)
    shift = 17.4  # px: the right image is the left one moved left by this disparity
    right = cv2.warpAffine(left, np.float32([[1, 0, -shift], [0, 1, 0]]), (400, 120), flags=cv2.INTER_LINEAR)
    keypoints_left = np.column_stack([rng.uniform(-5, 405, 300), rng.uniform(-5, 125, 300)]).astype(np.float32)
    # matched to within a pixel or so
    keypoints_right = keypoints_left - np.column_stack([shift + rng.uniform(-1.4, 1.4, 300), np.zeros(300)])

    disparity, valid = refine_disparities(left, right, keypoints_left, keypoints_right, 5, 2)

    expected = reference_disparities(left, right, keypoints_left, keypoints_right, 5, 2)
    np.testing.assert_array_equal(valid, np.isfinite(expected))
    np.testing.assert_allclose(disparity[valid], expected[valid], atol=1e-4)
    assert valid.sum() > 150  # measured 201 of 300 (the rest leave the image)
    errors = np.abs(disparity[valid] - shift)
    assert np.median(errors) < 0.2 and errors.max() < 1.0  # measured 0.08 and 0.62 px


def pnp_correspondences(rng: np.random.Generator, T_true: np.ndarray, noise_px: float,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points_prev triangulated from a noisy stereo pair, their noisy pixels after the step T_true, the indices of
    the 100 of 400 made wrong matches)."""
    points = visible_points(rng, 400, T_true)
    left = CAMERA.project(points) + rng.normal(0, noise_px, (len(points), 2))
    right = CAMERA.project(points - [CAMERA.baseline_m, 0, 0]) + rng.normal(0, noise_px, (len(points), 2))
    points_prev = triangulate_rectified(CAMERA, left, left[:, 0] - right[:, 0])
    current = CAMERA.project(transform_points(invert_transform(T_true), points))
    current += rng.normal(0, noise_px, current.shape)
    outliers = rng.choice(len(points), 100, replace=False)  # 25 % wrong matches
    current[outliers] = rng.uniform([0, 0], [CAMERA.width, CAMERA.height], (100, 2))
    return points_prev, current, outliers


def test_pnp_recovers_known_motion_despite_outliers_and_pixel_noise():
    T_true = known_step()
    points_prev, current, outliers = pnp_correspondences(np.random.default_rng(1), T_true, 0.1)

    estimate = estimate_pnp(points_prev, current, CAMERA, VOConfig())

    assert estimate is not None
    translation_error, rotation_error = pose_errors(estimate.T_prev_cam, T_true)
    # measured: 0.8 mm, 0.001 deg, 300 inliers, no outlier among them
    assert translation_error < 0.01
    assert rotation_error < 0.1
    assert np.isin(outliers, estimate.inliers).sum() <= 5
    assert estimate.num_inliers >= 280


def test_pnp_keeps_the_true_inliers_at_a_threshold_near_the_keypoint_noise():
    # Keypoints as noisy as the network's (~0.7 px apart in a pair) against PnP's 1 px threshold: a pose fitted to a
    # 4-point sample reprojects many true inliers farther than 1 px; the regrown consensus takes them back.
    T_true = known_step()
    points_prev, current, outliers = pnp_correspondences(np.random.default_rng(2), T_true, 0.35)
    config = VOConfig()
    true_inliers = np.flatnonzero(np.linalg.norm(CAMERA.project(transform_points(invert_transform(T_true),
                                                                                 points_prev)) - current, axis=1)
                                  <= config.pnp_reprojection_px)

    estimate = estimate_pnp(points_prev, current, CAMERA, config, regrow_consensus=True)

    assert estimate is not None
    translation_error, rotation_error = pose_errors(estimate.T_prev_cam, T_true)
    # measured: 2.6 mm, 0.019 deg, 97.9 % of the 238 true inliers, no outlier (the EPnP-kernel RANSAC,
    # regrow_consensus false: 9.6 mm, 96.2 %)
    assert translation_error < 0.005 and rotation_error < 0.05
    assert np.isin(true_inliers, estimate.inliers).mean() >= 0.97
    assert np.isin(outliers, estimate.inliers).sum() <= 2


URBAN_STEPS = 6  # `urban` seed 3 (a development seed), 10 Hz, ~0.9 m per step


@pytest.fixture(scope="module")
def urban_steps(tmp_path_factory, bundled_frontend):
    """(VO results, true T_prev_cam) of each step of a short `urban` run, stereo, at the defaults."""
    urban = render(tmp_path_factory.mktemp("urban"), "urban", 3, URBAN_STEPS + 1)
    vo = VisualOdometry(bundled_frontend, urban.camera, VOConfig())
    results = [vo.process(kitti_frame(urban, i)) for i in range(len(urban))]
    truth = [invert_transform(urban.poses[i - 1]) @ urban.poses[i] for i in range(1, len(urban))]
    return results[1:], truth


def test_stereo_pnp_recovers_the_true_steps_of_real_urban_frames(urban_steps):
    results, truth = urban_steps
    assert all(result.state is TrackingState.OK for result in results)
    errors = np.array([pose_errors(result.T_prev_cam, T) for result, T in zip(results, truth, strict=True)])
    # measured: 3.7-16.5 mm (mean 10.1), 0.012-0.041 deg; the EPnP-kernel RANSAC without the regrowing: 9.2-51.8 mm
    # (mean 20.5), up to 0.065 deg
    assert errors[:, 0].max() < 0.03 and errors[:, 0].mean() < 0.015
    assert errors[:, 1].max() < 0.06


def test_pnp_gives_none_for_too_few_points():
    assert estimate_pnp(np.ones((4, 3)), np.ones((4, 2)), CAMERA, VOConfig()) is None


@pytest.mark.parametrize("method", ["ransac", "usac"])
def test_two_view_initialisation_recovers_rotation_and_direction_of_travel(method):
    rng = np.random.default_rng(2)
    T_true = known_step()
    points = visible_points(rng, 400, T_true)
    previous = CAMERA.project(points) + rng.normal(0, 0.2, (len(points), 2))
    current = CAMERA.project(transform_points(invert_transform(T_true), points)) + rng.normal(0, 0.2, (len(points), 2))
    current[:80] = rng.uniform([0, 0], [CAMERA.width, CAMERA.height], (80, 2))

    found = initialize_two_view(previous, current, CAMERA, VOConfig(mode="mono", essential_method=method))

    assert found is not None and found.model == "essential" and found.num_points > 250
    _, rotation_error = pose_errors(np.block([[found.T_ref_cur[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]),
                                    np.block([[T_true[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]))
    direction = found.T_ref_cur[:3, 3]
    true_direction = T_true[:3, 3] / np.linalg.norm(T_true[:3, 3])
    direction_error = np.rad2deg(np.arccos(np.clip(direction @ true_direction, -1, 1)))
    # measured (ransac): direction 1.06 deg (the frame-to-frame essential matrix before: 1.0), rotation < 0.05
    assert rotation_error < 0.05
    assert direction_error < 2.5
    assert np.linalg.norm(direction) == pytest.approx(1.0)


def test_two_view_initialisation_refuses_a_pure_rotation_and_a_standstill():
    rng = np.random.default_rng(3)
    turn = transform_from_rvec(np.array([0.0, np.deg2rad(3.0), 0.0]), np.zeros(3))
    points = visible_points(rng, 400, turn)
    previous = CAMERA.project(points) + rng.normal(0, 0.2, (len(points), 2))
    for T in (turn, np.eye(4)):
        current = CAMERA.project(transform_points(invert_transform(T), points)) + rng.normal(0, 0.2, (len(points), 2))
        assert initialize_two_view(previous, current, CAMERA, VOConfig(mode="mono")) is None


def test_two_view_motion_at_any_parallax_keeps_the_rotation_of_a_short_baseline():
    # A turn starting at a crawl: too little parallax for an initialisation, but its rotation is what a frame
    # that no map places (after a loss) takes instead of constant velocity.
    rng = np.random.default_rng(4)
    T_true = transform_from_rvec(np.array([0.0, np.deg2rad(1.5), 0.0]), np.array([0.0, 0.0, 0.3]))
    points = visible_points(rng, 400, T_true)
    previous = CAMERA.project(points) + rng.normal(0, 0.3, (len(points), 2))
    current = CAMERA.project(transform_points(invert_transform(T_true), points)) + rng.normal(0, 0.3, (len(points), 2))
    config = VOConfig(mode="mono")

    assert initialize_two_view(previous, current, CAMERA, config) is None
    found = initialize_two_view(previous, current, CAMERA, config, min_parallax_deg=0.0, inlier_support=True)

    assert found is not None and found.parallax_deg < config.mono_min_parallax_deg
    _, rotation_error = pose_errors(np.block([[found.T_ref_cur[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]),
                                    np.block([[T_true[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]))
    # measured: 0.007 deg at a parallax of 0.39 deg (constant velocity from a straight drive: 1.5 deg)
    assert rotation_error < 0.2


def two_view_matches(rng: np.random.Generator, T_true: np.ndarray, count: int, noise_px: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Normalised matches previous -> current of `count` points seen over the motion T_prev_cam, with pixel noise."""
    points = visible_points(rng, count, T_true)
    previous = CAMERA.project(points) + rng.normal(0, noise_px, (len(points), 2))
    current = CAMERA.project(transform_points(invert_transform(T_true), points)) + rng.normal(0, noise_px,
                                                                                            (len(points), 2))
    return normalized(previous, CAMERA), normalized(current, CAMERA)


def test_sampson_jacobian_matches_central_differences():
    rng = np.random.default_rng(4)
    T_cur_prev = invert_transform(known_step())
    R, t = T_cur_prev[:3, :3], T_cur_prev[:3, 3] / np.linalg.norm(T_cur_prev[:3, 3])
    x_ref, x_cur = two_view_matches(rng, known_step(), 100, 2.0)
    h_ref, h_cur = np.c_[x_ref, np.ones(len(x_ref))], np.c_[x_cur, np.ones(len(x_cur))]
    residual, jacobian = sampson_errors(R, t, h_ref, h_cur)
    step = 1e-6
    numerical = np.stack([(sampson_errors(*moved_motion(R, t, step * axis), h_ref, h_cur)[0]
                           - sampson_errors(*moved_motion(R, t, -step * axis), h_ref, h_cur)[0]) / (2 * step)
                          for axis in np.eye(5)], axis=1)
    assert jacobian.shape == (len(x_ref), 5) and np.all(np.abs(residual) > 0)
    # measured: 1e-10 against entries up to 0.5
    np.testing.assert_allclose(jacobian, numerical, atol=1e-7 * np.abs(numerical).max())


def test_refinement_recovers_the_rotation_from_a_guess_half_a_degree_off_despite_outliers():
    rng = np.random.default_rng(5)
    T_true = known_step()
    x_ref, x_cur = two_view_matches(rng, T_true, 300, 0.5)
    x_cur[:60] = normalized(rng.uniform([0, 0], [CAMERA.width, CAMERA.height], (60, 2)), CAMERA)  # 20 % wrong
    guess = invert_transform(T_true @ transform_from_rvec(np.deg2rad([0.3, -0.4, 0.1]), np.zeros(3)))
    refined = refine_essential_motion(guess[:3, :], x_ref, x_cur, 1.0 / CAMERA.fx)
    T_refined = invert_transform(np.vstack([refined, [0, 0, 0, 1]]))
    _, rotation_error = pose_errors(np.block([[T_refined[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]),
                                    np.block([[T_true[:3, :3], np.zeros((3, 1))], [0, 0, 0, 1]]))
    direction = T_refined[:3, 3] / np.linalg.norm(T_refined[:3, 3])
    true_direction = T_true[:3, 3] / np.linalg.norm(T_true[:3, 3])
    # measured: 0.035 deg rotation, 0.76 deg direction from a guess 0.51 deg off (main's numerical Gauss-Newton:
    # the same); a guess whose direction is 6 deg off creeps along the rotation-direction valley instead
    assert rotation_error < 0.1
    assert np.rad2deg(np.arccos(np.clip(direction @ true_direction, -1, 1))) < 1.5
    h_ref, h_cur = np.c_[x_ref, np.ones(len(x_ref))], np.c_[x_cur, np.ones(len(x_cur))]

    def cauchy_cost(P: np.ndarray) -> float:
        residual, _ = sampson_errors(P[:, :3], P[:, 3] / np.linalg.norm(P[:, 3]), h_ref, h_cur)
        return float(np.sum(np.log1p((residual * CAMERA.fx) ** 2)))

    cost_guess, cost_refined = cauchy_cost(guess[:3]), cauchy_cost(refined)
    assert cost_refined < 0.6 * cost_guess  # measured: 493 against 933


def test_step_covariance_is_finite_and_grows_as_inliers_drop():
    config = VOConfig()
    variances = [np.diag(step_covariance(n, config)) for n in (500, 100, 20, 0)]
    for more, fewer in zip(variances, variances[1:], strict=False):
        assert np.all(fewer > more)


def test_lost_step_sigma_is_the_guessed_steps_own_size_on_top_of_a_one_inlier_step():
    config = VOConfig()
    guess = np.eye(4)
    guess[:3, :3], guess[:3, 3] = cv2.Rodrigues(np.array([0.0, 0.02, 0.0]))[0], [0.0, 0.0, 1.2]
    lost = np.diag(lost_step_covariance(guess, config))
    one_inlier = np.diag(step_covariance(1, config))
    np.testing.assert_allclose(lost, one_inlier + np.array([1.2**2] * 3 + [0.02**2] * 3))
    # Bounded: a 1.2 m guess gives a sigma of about 1.2 m, not the hundreds of m² of a blind scale factor.
    assert np.all(np.isfinite(lost)) and lost[0] < 2.0
    scaled = np.diag(lost_step_covariance(guess, VOConfig(lost_covariance_scale=4.0)))
    np.testing.assert_allclose(scaled, 4.0 * lost)


def three_views(rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cam_from_map (3×4) of a track's first view (the map frame), of the previous camera one step on and of the
    current one two steps on, with `count` map points that they see."""
    T_map_prev = known_step()
    T_map_cur = T_map_prev @ known_step()
    points = visible_points(rng, count, T_map_cur)
    return invert_transform(T_map_prev)[:3], invert_transform(T_map_cur)[:3], points


def projections(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    in_cam = transform_points(P, points)
    return in_cam[:, :2] / in_cam[:, 2:]


def perturbed_pose(P: np.ndarray, rotation_deg: tuple[float, float, float], translation_m: tuple[float, float, float]
                   ) -> np.ndarray:
    T = np.vstack([P, [0, 0, 0, 1]])
    return (transform_from_rvec(np.deg2rad(rotation_deg), np.array(translation_m)) @ T)[:3]


def test_local_refinement_recovers_the_pose_and_the_points_from_perturbed_ones():
    rng = np.random.default_rng(6)
    P_prev, P_cur, points = three_views(rng, 150)
    P_first = np.hstack([np.eye(3), np.zeros((3, 1))])
    views = [(P_first, projections(P_first, points)), (P_prev, projections(P_prev, points))]
    start_pose = perturbed_pose(P_cur, (0.3, -0.4, 0.2), (0.05, -0.03, 0.08))
    start_points = points * rng.uniform(0.9, 1.1, (len(points), 1))  # depths 10 % off
    P_refined, points_refined = refine_pose_and_points(start_pose, start_points, projections(P_cur, points), views,
                                                       2.0 / CAMERA.fx, iterations=8)
    # measured: 1e-15 and 1e-12 after 8 iterations (the past views fix the gauge and the scale)
    np.testing.assert_allclose(P_refined, P_cur, atol=1e-9)
    np.testing.assert_allclose(points_refined, points, atol=1e-6)


def test_local_refinement_lowers_the_robust_cost_and_the_pose_error_despite_outliers():
    rng = np.random.default_rng(7)
    P_prev, P_cur, points = three_views(rng, 200)
    P_first = np.hstack([np.eye(3), np.zeros((3, 1))])
    noise = 0.5 / CAMERA.fx

    def observed(P: np.ndarray) -> np.ndarray:
        return projections(P, points) + rng.normal(0, noise, (len(points), 2))

    views = [(P_first, observed(P_first)), (P_prev, observed(P_prev))]
    x_cur = observed(P_cur)
    x_cur[:20] += rng.uniform(-30, 30, (20, 2)) / CAMERA.fx  # 10 % mismatched in the current frame
    sigma = 2.0 / CAMERA.fx
    start_pose = perturbed_pose(P_cur, (0.2, 0.3, -0.1), (0.04, 0.02, -0.05))
    start_points = points * rng.uniform(0.95, 1.05, (len(points), 1))

    def cost(P: np.ndarray, X: np.ndarray) -> float:
        errors = [projections(P, X) - x_cur] + [projections(P_view, X) - x for P_view, x in views]
        return float(sum(np.sum(np.log1p(np.sum(e**2, axis=1) / sigma**2)) for e in errors))

    P_refined, points_refined = refine_pose_and_points(start_pose, start_points, x_cur, views, sigma)
    T_true, T_start, T_refined = (invert_transform(np.vstack([P, [0, 0, 0, 1]]))
                                  for P in (P_cur, start_pose, P_refined))
    # measured: cost 540 -> 125, rotation 0.37 -> 0.009 deg, position 6.7 -> 0.46 cm
    assert cost(P_refined, points_refined) < 0.3 * cost(start_pose, start_points)
    assert pose_errors(T_refined, T_true)[1] < 0.05 < pose_errors(T_start, T_true)[1]
    assert pose_errors(T_refined, T_true)[0] < 0.02 < pose_errors(T_start, T_true)[0]
