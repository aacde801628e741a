"""Exact rasteriser of textured planar quads: near clipping, plane homography warps, inverse-depth z-buffer.

1/z is affine in (u, v) over a plane, so the per-pixel depth test is exact; texture sampling uses each
plane's homography, so every rendered point lies exactly where the pinhole projection puts it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from yolopoint_ros.data.synth.geometry import NEAR_M, clip_polygon_near
from yolopoint_ros.data.synth.textures import Texture

FAR_M = 85.0
_SUBPIXEL_BITS = 4  # fixed-point vertex precision of cv2.fillConvexPoly


@dataclass
class MeshBuilder:
    """Collects quads of one rigid body (object frame) before they are frozen into a Mesh."""

    vertices: list[np.ndarray] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    texture_ids: list[int] = field(default_factory=list)
    two_sided: list[bool] = field(default_factory=list)

    def add_quad(self, corners: np.ndarray, texture_id: int, two_sided: bool = False,
                 tex_frame: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        """corners 4×3 in texture order (top-left, top-right, bottom-right, bottom-left), planar and convex.

        tex_frame (origin, e1, e2) maps texture coordinates (a, b) in [0, 1]² to origin + a·e1 + b·e2; by
        default the whole texture spans the quad. Seen from the front, e1 × e2 points away from the viewer.
        """
        corners = np.asarray(corners, dtype=float)
        if tex_frame is None:
            tex_frame = (corners[0], corners[1] - corners[0], corners[3] - corners[0])
        self.vertices.append(corners)
        self.frames.append(np.stack(tex_frame))
        self.texture_ids.append(texture_id)
        self.two_sided.append(two_sided)

    def build(self, owner: int = -1) -> Mesh:
        return Mesh(np.asarray(self.vertices, dtype=float).reshape(-1, 4, 3),
                    np.asarray(self.frames, dtype=float).reshape(-1, 3, 3),
                    np.asarray(self.texture_ids, dtype=np.int64), np.asarray(self.two_sided, dtype=bool), owner)


@dataclass(frozen=True)
class Mesh:
    """F quads of one rigid body: vertices F×4×3, texture frames F×3×3 (origin, e1, e2), ids; owner labels pixels."""

    vertices: np.ndarray
    frames: np.ndarray
    texture_ids: np.ndarray
    two_sided: np.ndarray
    owner: int = -1


@dataclass
class View:
    """One rendered camera view: BGR image, inverse depth (0 = nothing drawn), owner id per pixel."""

    image: np.ndarray
    inverse_depth: np.ndarray
    owner: np.ndarray | None


class Renderer:
    """Renders meshes placed by T_cam_obj into a pinhole image of the given intrinsics."""

    def __init__(self, K: np.ndarray, width: int, height: int, textures: list[Texture]):
        self.K = np.asarray(K, dtype=float)
        self.width, self.height = width, height
        self.textures = textures
        self._us = np.arange(width, dtype=np.float32)
        self._vs = np.arange(height, dtype=np.float32)
        ratio = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
        sky_top, sky_horizon = np.array([200, 150, 110], np.float32), np.array([235, 215, 200], np.float32)
        self._sky = np.broadcast_to(sky_top + (sky_horizon - sky_top) * ratio[..., None],
                                    (height, width, 3)).astype(np.uint8)
        self.ground_bgr = np.array([95, 110, 105], np.uint8)

    def _background(self, R_cam_world: np.ndarray) -> np.ndarray:
        """Sky above the horizon, a flat ground colour below (where no quad is drawn, e.g. beyond FAR_M)."""
        image = self._sky.copy()
        up_cam = R_cam_world @ np.array([0.0, -1.0, 0.0])
        line = up_cam @ np.linalg.inv(self.K)  # ray(u, v) · up = line · (u, v, 1); < 0: the ray points down
        rectangle = np.array([[0.0, 0.0], [self.width, 0.0], [self.width, self.height], [0.0, self.height]])
        below = []
        for i in range(4):  # clip the image rectangle to the half-plane below the horizon
            a, b = rectangle[i], rectangle[(i + 1) % 4]
            fa, fb = line[:2] @ a + line[2], line[:2] @ b + line[2]
            if fa < 0:
                below.append(a)
            if (fa < 0) != (fb < 0):
                below.append(a + fa / (fa - fb) * (b - a))
        if len(below) >= 3:
            points = np.round(np.asarray(below) * (1 << _SUBPIXEL_BITS)).astype(np.int32)
            cv2.fillConvexPoly(image, points, tuple(int(c) for c in self.ground_bgr), shift=_SUBPIXEL_BITS)
        return image

    def render(self, R_cam_world: np.ndarray, placed: list[tuple[Mesh, np.ndarray]], with_owner: bool) -> View:
        """Draw meshes given as (mesh, T_cam_obj); R_cam_world orients the horizon of the background."""
        image = self._background(R_cam_world)
        inverse_depth = np.zeros((self.height, self.width), np.float32)
        owner = np.full((self.height, self.width), -1, np.int16) if with_owner else None
        faces = [face + (mesh.owner,) for mesh, T_cam_obj in placed for face in self._visible_faces(mesh, T_cam_obj)]
        # Front to back: hidden faces then fail the depth test before their texture is warped.
        faces.sort(key=lambda face: float(face[0][:, 2].min()))
        for face in faces:
            self._draw(*face, image, inverse_depth, owner)
        return View(image, inverse_depth, owner)

    def _visible_faces(self, mesh: Mesh, T_cam_obj: np.ndarray) -> list[tuple]:
        if len(mesh.vertices) == 0:
            return []
        R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
        V = mesh.vertices @ R.T + t
        origin = mesh.frames[:, 0] @ R.T + t
        e1, e2 = mesh.frames[:, 1] @ R.T, mesh.frames[:, 2] @ R.T
        z = V[..., 2]
        keep = (z.max(axis=1) > NEAR_M) & (z.min(axis=1) < FAR_M)
        normal = np.cross(e1, e2)
        plane_d = np.einsum("ij,ij->i", normal, origin)  # normal · X = plane_d on the plane
        keep &= (plane_d > 0) | (mesh.two_sided & (plane_d != 0))
        in_front = z.min(axis=1) > NEAR_M
        safe_z = np.where(z > NEAR_M, z, 1.0)
        u = self.K[0, 0] * V[..., 0] / safe_z + self.K[0, 2]
        v = self.K[1, 1] * V[..., 1] / safe_z + self.K[1, 2]
        outside = (u.max(1) < -1) | (u.min(1) > self.width) | (v.max(1) < -1) | (v.min(1) > self.height)
        keep &= ~(in_front & outside)
        return [(V[i], origin[i], e1[i], e2[i], normal[i], plane_d[i], int(mesh.texture_ids[i]))
                for i in np.flatnonzero(keep)]

    def _draw(self, V: np.ndarray, origin: np.ndarray, e1: np.ndarray, e2: np.ndarray, normal: np.ndarray,
              plane_d: float, texture_id: int, owner_id: int, image: np.ndarray, inverse_depth: np.ndarray,
              owner: np.ndarray | None) -> None:
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        polygon = V if V[:, 2].min() >= NEAR_M else clip_polygon_near(V)
        if len(polygon) < 3:
            return
        u = fx * polygon[:, 0] / polygon[:, 2] + cx
        v = fy * polygon[:, 1] / polygon[:, 2] + cy
        x0, x1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, self.width)
        y0, y1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, self.height)
        if x1 <= x0 or y1 <= y0:
            return
        w, h = x1 - x0, y1 - y0

        mask = np.zeros((h, w), np.uint8)
        scale = 1 << _SUBPIXEL_BITS
        points = np.round(np.stack([u - x0, v - y0], axis=1) * scale).astype(np.int32)
        cv2.fillConvexPoly(mask, points, 1, lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)

        # Inverse depth over the plane normal·X = d with X = z·K⁻¹(u, v, 1).
        a = normal[0] / (fx * plane_d)
        b = normal[1] / (fy * plane_d)
        c = (normal[2] - normal[0] * cx / fx - normal[1] * cy / fy) / plane_d
        inv_z = (a * self._us[x0:x1])[None, :] + (b * self._vs[y0:y1] + c)[:, None]
        depth_region = inverse_depth[y0:y1, x0:x1]
        win = (mask > 0) & (inv_z > depth_region)
        if not win.any():
            return

        texture = self.textures[texture_id]
        level = self._mip_level(texture, e1, e2, polygon[:, 2])
        tex = texture.level(level)
        th, tw = tex.shape[:2]
        # Texel (x, y) of this level has its centre at texture coordinates ((x + .5)/tw, (y + .5)/th).
        H_tex = self.K @ np.stack([e1 / tw, e2 / th, origin + 0.5 * (e1 / tw + e2 / th)], axis=1)
        H_region = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ H_tex
        warped = cv2.warpPerspective(tex, H_region, (w, h), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        if texture.has_alpha:
            win &= warped[..., 3] > 127
            warped = warped[..., :3]
        np.copyto(depth_region, inv_z, where=win)
        np.copyto(image[y0:y1, x0:x1], warped, where=win[..., None])
        if owner is not None:
            np.copyto(owner[y0:y1, x0:x1], np.int16(owner_id), where=win)

    def _mip_level(self, texture: Texture, e1: np.ndarray, e2: np.ndarray, z: np.ndarray) -> int:
        """Finest level whose texels cover at least a pixel near the face's closest point: bilinear sampling of
        such texels integrates about a pixel, so edges stay sub-pixel accurate instead of aliasing."""
        tw, th = texture.size
        texel_m = min(np.linalg.norm(e1) / tw, np.linalg.norm(e2) / th)
        z_ref = min(float(z.max()), 1.5 * max(float(z.min()), NEAR_M))
        footprint_px = self.K[0, 0] * texel_m / z_ref
        if footprint_px >= 1.0:
            return 0
        return int(np.ceil(np.log2(1.0 / footprint_px)))
