"""The three scenarios: their routes and ego speeds, street cross-sections and traffic.

Lateral offsets d are metres from the ego lane's centre, positive to the right (KITTI drives on the right).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from yolopoint_ros.data.synth import textures as tx
from yolopoint_ros.data.synth.geometry import Path, make_pose, pitch_roll_rotation, yaw_rotation
from yolopoint_ros.data.synth.scene import SceneBuilder

SCENARIOS = ("urban", "highway", "alongside")
CAMERA_HEIGHT_M = 1.65
BEHIND_M, AHEAD_M = 30.0, 95.0  # world built this far behind the first and ahead of the last camera


@dataclass(frozen=True)
class Layout:
    """A street cross-section: bands (d_from, d_to), lines (d, dash, gap), rows of things at lateral d."""

    asphalt: list[tuple[float, float]]
    lines: list[tuple[float, float, float]]
    sidewalks: list[tuple[float, float]] = field(default_factory=list)
    grass: list[tuple[float, float]] = field(default_factory=list)
    facades: list[float] = field(default_factory=list)
    poles: list[tuple[float, float, float]] = field(default_factory=list)  # d, spacing, sign probability
    rails: list[float] = field(default_factory=list)
    trees: list[tuple[tuple[float, float], float]] = field(default_factory=list)  # d band, spacing
    parking: list[float] = field(default_factory=list)
    walkways: list[tuple[float, float]] = field(default_factory=list)


LAYOUTS = {
    "urban": Layout(
        asphalt=[(-7.5, 5.5)],
        lines=[(-1.75, 3.0, 6.0), (1.75, 3.0, 0.0), (-5.25, 3.0, 0.0), (3.25, 1.0, 1.0)],
        sidewalks=[(5.5, 9.0), (-11.0, -7.5)], facades=[9.0, -11.0],
        poles=[(5.9, 22.0, 0.5), (-7.9, 28.0, 0.4)], trees=[((7.8, 8.6), 35.0)],
        parking=[4.4, -6.4], walkways=[(6.2, 8.4), (-10.4, -8.2)]),
    "highway": Layout(
        asphalt=[(-6.6, 8.1), (-19.0, -7.4)],
        lines=[(-1.875, 6.0, 12.0), (1.875, 6.0, 12.0), (-5.625, 3.0, 0.0), (5.625, 3.0, 0.0),
               (-11.2, 6.0, 12.0), (-15.0, 6.0, 12.0), (-7.8, 3.0, 0.0), (-18.6, 3.0, 0.0)],
        grass=[(8.1, 32.0), (-7.4, -6.6), (-40.0, -19.0)], rails=[8.4, -7.0],
        poles=[(-7.0, 50.0, 0.0), (9.6, 140.0, 1.0)], trees=[((13.0, 30.0), 28.0), ((-38.0, -22.0), 33.0)]),
    "alongside": Layout(
        asphalt=[(-8.75, 4.0)],
        lines=[(-1.75, 3.0, 6.0), (-5.25, 3.0, 0.0), (1.75, 3.0, 0.0)],
        sidewalks=[(4.0, 7.5), (-12.25, -8.75)], facades=[7.5, -12.25],
        poles=[(4.4, 25.0, 0.5), (-9.2, 30.0, 0.3)], parking=[2.9], walkways=[(4.8, 7.0), (-11.8, -9.5)]),
}


def _curvature_profile(name: str, rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    """Piecewise-constant curvature: straights and arcs, as a street map would have them."""
    kappa = np.zeros_like(s)
    position = float(rng.uniform(20, 45))  # start on a straight: initialisation sees a plain scene
    while position < s[-1]:
        if name == "urban":
            radius, angle = float(rng.uniform(20, 30)), np.pi / 2 if rng.random() < 0.7 else np.pi / 4
            straight = float(rng.uniform(35, 90))
        elif name == "highway":
            radius, angle, straight = float(rng.uniform(400, 1000)), float(rng.uniform(0.1, 0.35)), 150.0
        else:
            radius, angle, straight = float(rng.uniform(150, 300)), float(rng.uniform(0.2, 0.5)), 100.0
        turn = radius * angle
        kappa[(s >= position) & (s < position + turn)] = float(rng.choice([-1.0, 1.0])) / radius
        position += turn + straight * float(rng.uniform(0.7, 1.3))
    return kappa


def _ego_speeds(name: str, rng: np.random.Generator, num_frames: int) -> np.ndarray:
    """Ego speed in m/frame (10 Hz) before the curve limit."""
    k = np.arange(num_frames)
    phase, period = float(rng.uniform(0, 2 * np.pi)), float(rng.uniform(70, 130))
    wave = np.sin(2 * np.pi * k / period + phase)
    if name == "urban":
        return np.clip(1.05 + 0.35 * wave, 0.6, 1.45)
    if name == "highway":
        return np.clip(2.5 + 0.4 * wave, 2.0, 3.0)
    return 1.0 + 0.12 * wave


def scenario_route(name: str, rng: np.random.Generator, num_frames: int) -> tuple[Path, np.ndarray, np.ndarray]:
    """The scenario's own drive: path, ego arc length per frame, T_scene_cam per frame (N×4×4)."""
    max_speed = {"urban": 1.45, "highway": 3.0, "alongside": 1.15}[name]
    s = np.arange(-BEHIND_M, num_frames * max_speed + AHEAD_M, 0.5)
    path = Path.from_curvature(s, _curvature_profile(name, rng, s), ground_y=CAMERA_HEIGHT_M)
    speeds = _ego_speeds(name, rng, num_frames)
    s_ego = np.zeros(num_frames)
    for k in range(1, num_frames):
        # Slow down for curves: at most 2.5 m/s² lateral acceleration.
        kappa = abs(float(path.curvature_at(s_ego[k - 1])))
        limit = np.sqrt(2.5 / kappa) / 10.0 if kappa > 1e-6 else np.inf
        s_ego[k] = s_ego[k - 1] + min(speeds[k], max(limit, 0.5))
    # Body motion: a few tenths of a degree of pitch and roll, zero at the first frame.
    k = np.arange(num_frames)
    phases = rng.uniform(0, 2 * np.pi, 4)
    pitch = 0.004 * (np.sin(2 * np.pi * k / 23 + phases[0]) - np.sin(phases[0])) \
        + 0.002 * (np.sin(2 * np.pi * k / 7 + phases[1]) - np.sin(phases[1]))
    roll = 0.003 * (np.sin(2 * np.pi * k / 31 + phases[2]) - np.sin(phases[2]))
    poses = np.stack([
        make_pose(yaw_rotation(float(path.heading_at(s_ego[i]))) @ pitch_roll_rotation(pitch[i], roll[i]),
                  path.point(s_ego[i]) - np.array([0.0, CAMERA_HEIGHT_M, 0.0]))
        for i in range(num_frames)
    ])
    return path, s_ego, poses


def build_street(builder: SceneBuilder, layout: Layout) -> None:
    """Static world of a cross-section along the whole path."""
    rng = builder.rng
    s0, s1 = builder.path.length_range
    for d_a, d_b in layout.asphalt:
        width = d_b - d_a
        pool = [builder.texture(tx.asphalt(rng, int(width * 40), 120)) for _ in range(6)]
        builder.ground_strip(s0, s1, d_a, d_b, pool, 3.0)
    paint = [builder.texture(tx.paint(rng, 6, 120)) for _ in range(3)]
    for d, dash, gap in layout.lines:
        builder.markings(s0, s1, d, 0.15, dash, gap, paint)
    for d_a, d_b in layout.sidewalks:
        pool = [builder.texture(tx.paving(rng, int((d_b - d_a) * 40), 120, 16)) for _ in range(4)]
        builder.ground_strip(s0, s1, d_a, d_b, pool, 3.0, lift_m=0.12)
        curb = builder.texture(tx.paving(rng, 120, 6, 40))
        road_side = d_a if abs(d_a) < abs(d_b) else d_b
        builder.curb(s0, s1, road_side, 0.12, curb, faces_right=road_side > 0)
    for d_a, d_b in layout.grass:
        pool = [builder.texture(tx.grass(rng, int((d_b - d_a) * 20), 120)) for _ in range(4)]
        builder.ground_strip(s0, s1, d_a, d_b, pool, 6.0)
    for d in layout.facades:
        builder.buildings(s0, s1, d)
    for d, spacing, sign_probability in layout.poles:
        builder.poles(s0, s1, d, spacing, sign_probability)
    for d in layout.rails:
        builder.rail(s0, s1, d)
    for band, spacing in layout.trees:
        builder.trees(s0, s1, band, spacing)


def _vehicle_class(rng: np.random.Generator, truck_share: float) -> str:
    r = rng.random()
    return "Truck" if r < truck_share else ("Van" if r < truck_share + 0.12 else "Car")


def populate(builder: SceneBuilder, name: str, layout: Layout, s_ego: np.ndarray) -> None:
    """Parked and moving actors of a scenario around the ego's drive s_ego (arc length per frame)."""
    rng, path, n = builder.rng, builder.path, len(s_ego)
    s0, s1 = builder.path.length_range
    k = np.arange(n, dtype=float)
    route = s_ego[-1] - s_ego[0]

    for d in layout.parking:
        for slot in np.arange(s0 + 8.0, s1 - 8.0, 6.5):
            if rng.random() > 0.55 or abs(float(path.curvature_at(slot))) > 0.01:
                continue
            r = rng.random()
            cls = "Misc" if r < 0.05 else ("Van" if r < 0.2 else "Car")
            yaw = 0.0 if rng.random() < 0.7 else np.pi
            builder.add_actor(cls, lambda h, s=slot, d=d, yaw=yaw: np.repeat(path.pose(s, d, h, yaw)[None], n, 0))

    for band in layout.walkways:
        for _ in range(int((s1 - s0) / 12)):
            start, d = float(rng.uniform(s0, s1)), float(rng.uniform(*band))
            speed = 0.0 if rng.random() < 0.25 else float(rng.uniform(0.08, 0.15)) * float(rng.choice([-1, 1]))
            yaw = 0.0 if speed >= 0 else np.pi
            builder.add_actor("Pedestrian", lambda h, a=start, v=speed, d=d, yaw=yaw:
                              builder.follow_lane(a + v * k, d, h, yaw != 0.0))

    def drive(cls: str, start: float, speed: float, d: float) -> None:
        builder.add_actor(cls, lambda h: builder.follow_lane(start + speed * k, d, h, speed < 0))

    if name == "urban":
        for _ in range(max(2, int(route / 30))):
            drive(_vehicle_class(rng, 0.1), float(rng.uniform(s_ego[0] + 30, s1)), -float(rng.uniform(0.8, 1.3)),
                  -3.5)
        for _ in range(int(rng.integers(1, 3))):
            drive("Car", float(rng.uniform(20, 45)), float(rng.uniform(1.55, 1.8)), 0.0)
        for _ in range(int(rng.integers(2, 4))):
            drive("Cyclist", float(rng.uniform(15, 0.7 * route + 30)), float(rng.uniform(0.35, 0.6)), 2.5)
    elif name == "highway":
        mean = route / max(n - 1, 1)
        for lane, factor in ((-3.75, (1.1, 1.3)), (3.75, (0.7, 0.9))):
            for _ in range(max(1, int(route / 90))):
                cls = _vehicle_class(rng, 0.5 if lane > 0 else 0.1)
                drive(cls, float(rng.uniform(s0 + 10, s1 - 40)), mean * float(rng.uniform(*factor)), lane)
        for lane in (-9.3, -13.1):
            for _ in range(max(1, int(route / 60))):
                drive(_vehicle_class(rng, 0.2), float(rng.uniform(s_ego[0] + 40, s1 + route)),
                      -float(rng.uniform(2.2, 3.2)), lane)
    elif name == "alongside":
        # The big vehicle beside/ahead drifts forward by a few metres over the whole sequence: nearly the
        # ego's speed, so its keypoints look static to a VO that does not filter them.
        drift = 2.0 + 5.0 * k / max(n - 1, 1) + 1.5 * np.sin(2 * np.pi * k / 60)
        builder.add_actor("Truck", lambda h: np.stack([path.pose(float(s), -3.5, h) for s in s_ego + drift]))
        ahead = 13.0 + 3.0 * np.sin(2 * np.pi * k / 90 + float(rng.uniform(0, 6)))
        builder.add_actor("Truck", lambda h: np.stack([path.pose(float(s), 0.0, h) for s in s_ego + ahead]))
        for _ in range(max(2, int(route / 35))):
            drive(_vehicle_class(rng, 0.1), float(rng.uniform(s_ego[0] + 30, s1)), -float(rng.uniform(0.8, 1.3)),
                  -7.0)
    else:
        raise ValueError(f"unknown scenario {name!r}; use one of {SCENARIOS}")

