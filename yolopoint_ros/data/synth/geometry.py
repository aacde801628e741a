"""Rigid poses in KITTI camera axes (x right, y down, z forward), the road centre-line path, near clipping."""

from __future__ import annotations

import numpy as np

NEAR_M = 0.5  # near plane of the renderer and of the label projection


def yaw_rotation(yaw: float) -> np.ndarray:
    """Rotation about the (down) y axis: yaw 0 looks along +z, positive yaw turns towards +x (right)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pitch_roll_rotation(pitch: float, roll: float) -> np.ndarray:
    """Small body rotation: pitch about x (positive nose down in y-down axes), roll about z."""
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R_x = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    R_z = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return R_x @ R_z


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ t)


class Path:
    """The ego lane's centre line on the ground, sampled by arc length s (m).

    point(s, d) is the ground point at lateral offset d (m, positive to the right of the direction of travel).
    """

    def __init__(self, s: np.ndarray, ground_xyz: np.ndarray, heading: np.ndarray):
        self.s = np.asarray(s, dtype=float)
        self.ground_xyz = np.asarray(ground_xyz, dtype=float)
        self.heading = np.unwrap(np.asarray(heading, dtype=float))

    @staticmethod
    def from_curvature(s: np.ndarray, curvature: np.ndarray, ground_y: float) -> Path:
        """Integrate heading and position from a curvature profile sampled on a uniform grid s (s[0] <= 0)."""
        ds = np.diff(s, prepend=s[0])
        heading = np.cumsum(curvature * ds)
        i0 = int(np.searchsorted(s, 0.0))
        heading -= heading[i0]  # heading 0 (along +z) where the ego starts
        x = np.cumsum(np.sin(heading) * ds)
        z = np.cumsum(np.cos(heading) * ds)
        ground = np.stack([x - x[i0], np.full_like(x, ground_y), z - z[i0]], axis=1)
        return Path(s, ground, heading)

    @staticmethod
    def from_camera_centres(centres: np.ndarray, camera_height_m: float, before_m: float, after_m: float,
                            step_m: float = 0.5) -> tuple[Path, np.ndarray]:
        """A path through camera centres (N×3, y down), extended straight before and after.

        Returns the path and the arc length of every centre. The ground lies camera_height_m below each centre.
        """
        centres = np.asarray(centres, dtype=float)
        steps = np.linalg.norm(np.diff(centres[:, [0, 2]], axis=0), axis=1)
        s_centres = np.concatenate([[0.0], np.cumsum(steps)])
        moving = np.concatenate([[True], steps > 1e-6])
        s_known, xyz_known = s_centres[moving], centres[moving]
        if len(s_known) < 2:  # a camera that never moves: look straight ahead
            s_known = np.array([0.0, 1.0])
            xyz_known = np.stack([centres[0], centres[0] + np.array([0.0, 0.0, 1.0])])
        s_grid = np.arange(-before_m, s_known[-1] + after_m + step_m, step_m)
        xyz = np.stack([np.interp(s_grid, s_known, xyz_known[:, k]) for k in range(3)], axis=1)
        # Straight extensions along the first and last directions of travel.
        for end, sign in ((0, -1.0), (-1, 1.0)):
            a, b = (xyz_known[0], xyz_known[1]) if end == 0 else (xyz_known[-2], xyz_known[-1])
            direction = (b - a) / max(np.linalg.norm(b - a), 1e-9)
            outside = s_grid < 0 if end == 0 else s_grid > s_known[-1]
            origin = xyz_known[0] if end == 0 else xyz_known[-1]
            offset = (s_grid[outside] - (0.0 if end == 0 else s_known[-1]))[:, None]
            xyz[outside] = origin + sign * np.abs(offset) * direction
        # Headings from a smoothed centre line (poses are noisy at the centimetre level).
        kernel = np.ones(9) / 9.0
        padded = np.pad(xyz[:, [0, 2]], ((4, 4), (0, 0)), mode="edge")
        smooth = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)], axis=1)
        d = np.gradient(smooth, axis=0)
        heading = np.arctan2(d[:, 0], d[:, 1])
        ground = xyz.copy()
        ground[:, 1] += camera_height_m
        return Path(s_grid, ground, heading), s_centres

    @property
    def length_range(self) -> tuple[float, float]:
        return float(self.s[0]), float(self.s[-1])

    def heading_at(self, s: np.ndarray | float) -> np.ndarray:
        return np.interp(s, self.s, self.heading)

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        return np.interp(s, self.s, np.gradient(self.heading, self.s))

    def point(self, s: np.ndarray | float, d: np.ndarray | float = 0.0) -> np.ndarray:
        """Ground point(s) at arc length s and lateral offset d; shape (..., 3)."""
        s = np.asarray(s, dtype=float)
        base = np.stack([np.interp(s, self.s, self.ground_xyz[:, k]) for k in range(3)], axis=-1)
        yaw = self.heading_at(s)
        right = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=-1)
        return base + np.asarray(d, dtype=float)[..., None] * right

    def pose(self, s: float, d: float, height_m: float, yaw_offset: float = 0.0) -> np.ndarray:
        """T_scene_obj of a body whose origin is height_m above the ground at (s, d), facing along the path."""
        origin = self.point(s, d) - np.array([0.0, height_m, 0.0])
        return make_pose(yaw_rotation(float(self.heading_at(s)) + yaw_offset), origin)


def clip_polygon_near(vertices_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (k×3, camera frame) to z >= near."""
    out = []
    k = len(vertices_cam)
    for i in range(k):
        a, b = vertices_cam[i], vertices_cam[(i + 1) % k]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def box_corners(size_whl: tuple[float, float, float]) -> np.ndarray:
    """8×3 corners of a box centred at the origin: width along x, height along y, length along z."""
    w, h, length = (0.5 * v for v in size_whl)
    return np.array([[sx * w, sy * h, sz * length] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def clip_box_near(corners_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """Corners in front of the near plane plus the edge crossings: what the box shows of itself (m×3)."""
    points = [c for c in corners_cam if c[2] >= near]
    for a, b in BOX_EDGES:
        za, zb = corners_cam[a, 2], corners_cam[b, 2]
        if (za >= near) != (zb >= near):
            t = (near - za) / (zb - za)
            points.append(corners_cam[a] + t * (corners_cam[b] - corners_cam[a]))
    return np.asarray(points).reshape(-1, 3)
