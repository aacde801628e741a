"""The synthetic world's pieces built along a Path: ground strips, markings, buildings, poles, rails, trees,
and the labelled actors (vehicles, pedestrians, cyclists) with their per-frame poses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from yolopoint_ros.data.synth import textures as tx
from yolopoint_ros.data.synth.geometry import Path
from yolopoint_ros.data.synth.renderer import Mesh, MeshBuilder

DOWN = np.array([0.0, 1.0, 0.0])


@dataclass
class Actor:
    """A labelled object: a box-shaped body of size (width, height, length), posed per frame (T_scene_obj)."""

    track_id: int
    class_name: str
    size_whl: tuple[float, float, float]
    mesh: Mesh
    poses: np.ndarray  # N×4×4


@dataclass
class Scene:
    """A built world: the textures, the static quads (scene frame) and the actors."""

    textures: list[tx.Texture]
    static: Mesh
    actors: list[Actor]


def box_faces(size_whl: tuple[float, float, float]) -> dict[str, np.ndarray]:
    """Corners (4×3, texture order, seen from outside) of a centred box's front/back/right/left/top faces."""
    w, h, length = (0.5 * v for v in size_whl)
    return {
        "front": np.array([[w, -h, length], [-w, -h, length], [-w, h, length], [w, h, length]]),
        "back": np.array([[-w, -h, -length], [w, -h, -length], [w, h, -length], [-w, h, -length]]),
        "right": np.array([[w, -h, -length], [w, -h, length], [w, h, length], [w, h, -length]]),
        "left": np.array([[-w, -h, length], [-w, -h, -length], [-w, h, -length], [-w, h, length]]),
        "top": np.array([[-w, -h, length], [w, -h, length], [w, -h, -length], [-w, -h, -length]]),
    }


@dataclass
class SceneBuilder:
    """Accumulates textures, static quads and actors; every random choice comes from `rng`, in call order."""

    path: Path
    rng: np.random.Generator
    textures: list[tx.Texture] = field(default_factory=list)
    static: MeshBuilder = field(default_factory=MeshBuilder)
    actors: list[Actor] = field(default_factory=list)

    def texture(self, image: np.ndarray) -> int:
        self.textures.append(tx.Texture(image))
        return len(self.textures) - 1

    def build(self) -> Scene:
        return Scene(self.textures, self.static.build(), self.actors)

    # ---------------------------------------------------------------- ground
    def ground_strip(self, s0: float, s1: float, d_a: float, d_b: float, pool: list[int], tile_m: float,
                     lift_m: float = 0.0) -> None:
        """Trapezoid tiles covering lateral band [d_a, d_b] from s0 to s1, lifted lift_m above the ground."""
        up = np.array([0.0, -lift_m, 0.0])
        for s in np.arange(s0, s1, tile_m):
            s_far = min(s + tile_m, s1)
            near_a, near_b = self.path.point(s, d_a) + up, self.path.point(s, d_b) + up
            far_a, far_b = self.path.point(s_far, d_a) + up, self.path.point(s_far, d_b) + up
            forward = far_a + far_b - near_a - near_b
            if np.dot(far_a - near_a, forward) <= 0 or np.dot(far_b - near_b, forward) <= 0:
                continue  # the inner edge folds over itself on a tight curve: leave a hole
            corners = np.stack([far_a, far_b, near_b, near_a])
            # Make the tile exactly planar (the ground may climb): near_b on the plane of the other three.
            normal = np.cross(corners[1] - corners[0], corners[3] - corners[0])
            corners[2, 1] -= np.dot(normal, corners[2] - corners[0]) / normal[1]
            self.static.add_quad(corners, int(self.rng.choice(pool)))

    def markings(self, s0: float, s1: float, d: float, width_m: float, dash_m: float, gap_m: float,
                 pool: list[int]) -> None:
        """A painted line at lateral d: dashes of dash_m every dash_m + gap_m (gap 0 = solid)."""
        period = dash_m + gap_m
        for start in np.arange(np.floor(s0 / period) * period, s1, period):
            self.ground_strip(start, start + dash_m, d - width_m / 2, d + width_m / 2, pool, 3.0, lift_m=0.02)

    def curb(self, s0: float, s1: float, d: float, height_m: float, texture_id: int, faces_right: bool) -> None:
        """A vertical curb face at lateral d, seen from the road side."""
        for s in np.arange(s0, s1, 3.0):
            a, b = (s, min(s + 3.0, s1)) if not faces_right else (min(s + 3.0, s1), s)
            top_a = self.path.point(a, d) - height_m * DOWN
            top_b = self.path.point(b, d) - height_m * DOWN
            self.static.add_quad(np.stack([top_a, top_b, top_b + height_m * DOWN, top_a + height_m * DOWN]),
                                 texture_id)

    # ------------------------------------------------------------- buildings
    def buildings(self, s0: float, s1: float, d_front: float, px_per_m: float = 25.0) -> None:
        """A row of facades at lateral d_front (sign = side), with gaps, side walls and random set-backs."""
        side = 1.0 if d_front > 0 else -1.0
        s = s0 + float(self.rng.uniform(0, 6))
        while s < s1:
            width = float(self.rng.uniform(8, 22))
            height = float(self.rng.uniform(7, 20))
            d = d_front + side * float(self.rng.uniform(0, 2.5))
            w_px, h_px = int(width * px_per_m), int(height * px_per_m)
            front = self.texture(tx.facade(self.rng, w_px, h_px, px_per_m))
            wall = self.texture(tx.plain_wall(self.rng, 120, int(height * 8)))
            self._facade(s, s + width, d, height, front)
            depth = float(self.rng.uniform(6, 12))
            for s_end in (s, s + width):
                if np.abs(self.path.curvature_at(s_end) * d) > 0.35:
                    continue  # its facade is left out at this corner (see _facade)
                near, far = self.path.point(s_end, d), self.path.point(s_end, d + side * depth)
                top = -height * DOWN
                self.static.add_quad(np.stack([near + top, far + top, far, near]), wall, two_sided=True)
            s += width + (float(self.rng.uniform(2, 8)) if self.rng.random() < 0.35 else 0.0)

    def _facade(self, s_a: float, s_b: float, d: float, height: float, texture_id: int) -> None:
        # Pieces of <= 3 m follow curves; each maps its share of the one facade texture.
        pieces = np.linspace(s_a, s_b, int(np.ceil((s_b - s_a) / 3.0)) + 1)
        fractions = (pieces - s_a) / (s_b - s_a)
        if d > 0:  # seen from the road on the right: texture left is further along the path
            pieces, fractions = pieces[::-1], 1.0 - fractions[::-1]
        for i in range(len(pieces) - 1):
            if np.abs(self.path.curvature_at(pieces[i]) * d) > 0.35:
                continue  # too tight a corner for a straight facade piece
            top_i = self.path.point(pieces[i], d) - height * DOWN
            top_j = self.path.point(pieces[i + 1], d) - height * DOWN
            e1 = (top_j - top_i) / (fractions[i + 1] - fractions[i])
            origin = top_i - fractions[i] * e1
            corners = np.stack([top_i, top_j, top_j + height * DOWN, top_i + height * DOWN])
            self.static.add_quad(corners, texture_id, tex_frame=(origin, e1, height * DOWN))

    # ------------------------------------------------------------ street kit
    def static_box(self, T_scene_obj: np.ndarray, size_whl: tuple[float, float, float], texture_id: int,
                   faces: tuple[str, ...] = ("front", "back", "right", "left")) -> None:
        R, t = T_scene_obj[:3, :3], T_scene_obj[:3, 3]
        for name, corners in box_faces(size_whl).items():
            if name in faces:
                self.static.add_quad(corners @ R.T + t, texture_id)

    def poles(self, s0: float, s1: float, d: float, spacing_m: float, sign_probability: float) -> None:
        """Street-light / sign poles at lateral d, some with a sign panel facing the traffic."""
        metal = self.texture(tx.metal(self.rng, 8, 64))
        for s in np.arange(s0 + float(self.rng.uniform(0, spacing_m)), s1, spacing_m):
            s = s + float(self.rng.uniform(-0.2, 0.2)) * spacing_m
            height = float(self.rng.uniform(3.5, 6.5))
            self.static_box(self.path.pose(s, d, height / 2), (0.14, height, 0.14), metal)
            if self.rng.random() < sign_probability:
                size = float(self.rng.uniform(0.5, 0.9))
                panel = self.texture(tx.sign(self.rng, 48, 48))
                T = self.path.pose(s - 0.1, d - np.sign(d) * size / 2, 2.2 + size / 2, yaw_offset=np.pi)
                corners = box_faces((size, size, 0.0))["front"] @ T[:3, :3].T + T[:3, 3]
                self.static.add_quad(corners, panel, two_sided=True)

    def rail(self, s0: float, s1: float, d: float, post_spacing_m: float = 4.0) -> None:
        """A guard rail (0.35 m beam at 0.45-0.8 m) with posts, two-sided, repetitive texture."""
        beam = self.texture(tx.guard_rail(self.rng, 160, 14, post_px=40))
        post = self.texture(tx.metal(self.rng, 6, 30))
        for s in np.arange(s0, s1, 4.0):
            a, b = self.path.point(s, d), self.path.point(min(s + 4.0, s1), d)
            top, bottom = -0.8 * DOWN, -0.45 * DOWN
            self.static.add_quad(np.stack([a + top, b + top, b + bottom, a + bottom]), beam, two_sided=True)
        for s in np.arange(s0, s1, post_spacing_m):
            foot = self.path.point(s, d + np.sign(d) * 0.15)
            along = self.path.point(s + 0.1, d + np.sign(d) * 0.15) - foot
            corners = np.stack([foot - 0.75 * DOWN, foot + along - 0.75 * DOWN, foot + along, foot])
            self.static.add_quad(corners, post, two_sided=True)

    def trees(self, s0: float, s1: float, d_range: tuple[float, float], spacing_m: float) -> None:
        """Trees: a trunk and two crossed foliage billboards (alpha), scattered in a lateral band."""
        bark = self.texture(tx.metal(self.rng, 8, 32))
        crowns = [self.texture(tx.foliage(self.rng, 96, 96)) for _ in range(4)]
        for s in np.arange(s0 + float(self.rng.uniform(0, spacing_m)), s1, spacing_m):
            s = s + float(self.rng.uniform(-0.4, 0.4)) * spacing_m
            d = float(self.rng.uniform(*d_range))
            height = float(self.rng.uniform(4, 9))
            crown_m = float(self.rng.uniform(2.5, 5.0))
            self.static_box(self.path.pose(s, d, height / 2), (0.3, height, 0.3), bark)
            for yaw in (0.0, np.pi / 2):
                T = self.path.pose(s, d, height, yaw_offset=yaw + float(self.rng.uniform(0, 0.5)))
                corners = box_faces((crown_m, crown_m, 0.0))["front"] @ T[:3, :3].T + T[:3, 3]
                self.static.add_quad(corners, int(self.rng.choice(crowns)), two_sided=True)

    # ---------------------------------------------------------------- actors
    def add_actor(self, class_name: str, motion: Callable[[float], np.ndarray]) -> Actor:
        """A new actor of a class, its size and textures drawn from the rng.

        motion(half_height_m) gives the N×4×4 poses T_scene_obj of the box centre (half its height above ground).
        """
        rng = self.rng
        mesh = MeshBuilder()
        if class_name in ("Car", "Van"):
            size = (float(rng.uniform(1.7, 1.9)), float(rng.uniform(1.4, 1.6)), float(rng.uniform(3.9, 4.7)))
            if class_name == "Van":
                size = (float(rng.uniform(1.9, 2.1)), float(rng.uniform(1.9, 2.4)), float(rng.uniform(4.6, 5.4)))
            px = 50.0
            body = tuple(int(v) for v in rng.integers(20, 235, 3))
            side = self.texture(tx.car_side(rng, int(size[2] * px), int(size[1] * px), body))
            faces = {"right": side, "left": side,
                     "front": self.texture(tx.car_end(rng, int(size[0] * px), int(size[1] * px), body, True)),
                     "back": self.texture(tx.car_end(rng, int(size[0] * px), int(size[1] * px), body, False)),
                     "top": self.texture(tx.roof(rng, int(size[0] * px), int(size[2] * px), body))}
        elif class_name in ("Truck", "Tram"):
            bus = class_name == "Tram" or rng.random() < 0.5
            size = (2.55, float(rng.uniform(3.0, 3.8)), float(rng.uniform(9.0, 12.5)))
            px = 45.0
            side = self.texture(tx.advert_side(rng, int(size[2] * px), int(size[1] * px), px, bus))
            other = self.texture(tx.advert_side(rng, int(size[2] * px), int(size[1] * px), px, bus))
            faces = {"right": side, "left": other,
                     "front": self.texture(tx.truck_end(rng, int(size[0] * px), int(size[1] * px), True)),
                     "back": self.texture(tx.truck_end(rng, int(size[0] * px), int(size[1] * px), False)),
                     "top": self.texture(tx.metal(rng, 64, 256))}
        elif class_name == "Pedestrian":
            size = (0.5, float(rng.uniform(1.55, 1.9)), 0.35)
            px = 80.0
            front = self.texture(tx.person(rng, int(size[0] * px), int(size[1] * px), False))
            side = self.texture(tx.person(rng, int(size[2] * px), int(size[1] * px), True))
            faces = {"front": front, "back": front, "right": side, "left": side}
        elif class_name == "Cyclist":
            size = (0.6, 1.75, 1.8)
            px = 60.0
            end = self.texture(tx.cyclist(rng, int(size[0] * px), int(size[1] * px), False))
            side = self.texture(tx.cyclist(rng, int(size[2] * px), int(size[1] * px), True))
            faces = {"front": end, "back": end, "right": side, "left": side}
        elif class_name == "Misc":  # a skip / container
            size = (float(rng.uniform(1.4, 2.0)), float(rng.uniform(1.1, 1.5)), float(rng.uniform(1.8, 3.0)))
            wall = self.texture(tx.plain_wall(rng, 80, 60))
            faces = {name: wall for name in ("front", "back", "right", "left", "top")}
        else:
            raise ValueError(f"no synthetic model for class {class_name!r}")
        for name, corners in box_faces(size).items():
            if name in faces:
                mesh.add_quad(corners, faces[name])
        actor = Actor(len(self.actors) + 1, class_name, size, mesh.build(owner=len(self.actors)),
                      motion(size[1] / 2))
        self.actors.append(actor)
        return actor

    def follow_lane(self, s_per_frame: np.ndarray, d: float, height_m: float, oncoming: bool) -> np.ndarray:
        """N×4×4 poses of a body riding the lane at lateral d with arc length s_per_frame[k]."""
        yaw = np.pi if oncoming else 0.0
        return np.stack([self.path.pose(float(s), d, height_m, yaw) for s in s_per_frame])
