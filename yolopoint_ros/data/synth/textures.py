"""Procedural textures (numpy + OpenCV drawing) with real corners, and their cached mip pyramids.

Every texture is a uint8 BGR (or BGRA, alpha = silhouette) array made from the caller's numpy Generator.
"""

from __future__ import annotations

import cv2
import numpy as np


class Texture:
    """A texture and its mip levels (box-filtered halvings), built once and reused every frame."""

    def __init__(self, image: np.ndarray):
        self.levels = [np.ascontiguousarray(image)]
        self.has_alpha = image.ndim == 3 and image.shape[2] == 4

    def level(self, index: int) -> np.ndarray:
        while len(self.levels) <= index:
            top = self.levels[-1]
            h, w = top.shape[:2]
            if min(h, w) < 8:
                return top
            self.levels.append(cv2.resize(top, (w // 2, h // 2), interpolation=cv2.INTER_AREA))
        return self.levels[index]

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.levels[0].shape[:2]
        return w, h


def noise(rng: np.random.Generator, h: int, w: int, cell_px: float, octaves: int = 3) -> np.ndarray:
    """Smooth multi-octave value noise, float32 about unit variance."""
    out = np.zeros((h, w), np.float32)
    amplitude, total = 1.0, 0.0
    for _ in range(octaves):
        gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amplitude
        amplitude *= 0.5
        cell_px = max(1.0, cell_px / 2.0)
    return out / total


def _colour_field(base_bgr: tuple[float, float, float], field: np.ndarray, contrast: float) -> np.ndarray:
    image = np.empty(field.shape + (3,), np.float32)
    for k in range(3):
        image[..., k] = base_bgr[k] + contrast * field
    return image


def _to_u8(image: np.ndarray) -> np.ndarray:
    return np.clip(image, 0, 255).astype(np.uint8)


def _speckle(rng: np.random.Generator, image: np.ndarray, density: float, strength: float) -> None:
    h, w = image.shape[:2]
    count = int(h * w * density)
    ys, xs = rng.integers(0, h, count), rng.integers(0, w, count)
    image[ys, xs] += rng.choice([-strength, strength], count)[:, None]


def _random_colour(rng: np.random.Generator, lo: int = 30, hi: int = 230) -> tuple[int, int, int]:
    return tuple(int(v) for v in rng.integers(lo, hi, 3))  # type: ignore[return-value]


def _glyphs(rng: np.random.Generator, image: np.ndarray, x0: int, y0: int, x1: int, y1: int,
            colour: tuple[int, int, int]) -> None:
    """Text-like blocks: a row of small rectangles and bars inside a box (signs, plates, adverts)."""
    height = y1 - y0
    if height < 3 or x1 - x0 < 3:
        return
    x = x0 + max(1, height // 6)
    while x < x1 - 2:
        gw = int(rng.integers(max(1, height // 4), max(2, height // 2) + 1))
        kind = rng.integers(0, 3)
        top = y0 + max(1, height // 6)
        bottom = y1 - max(1, height // 6)
        if kind == 0:
            cv2.rectangle(image, (x, top), (min(x + gw, x1 - 1), bottom), colour, -1)
        elif kind == 1:
            cv2.rectangle(image, (x, top), (min(x + gw, x1 - 1), bottom), colour, max(1, height // 8))
        else:
            cv2.line(image, (x, bottom), (min(x + gw, x1 - 1), top), colour, max(1, height // 7))
        x += gw + max(1, height // 5)


def asphalt(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    grey = float(rng.uniform(70, 105))
    field = noise(rng, h, w, 24.0, 4)
    image = _colour_field((grey + 4, grey + 2, grey), field, 10.0)
    _speckle(rng, image, 0.04, 30.0)
    for _ in range(int(rng.integers(2, 6))):  # cracks and repair patches: corners on the road
        if rng.random() < 0.5:
            points = np.cumsum(rng.normal(0, 8, (8, 2)), axis=0) + rng.uniform(0, [w, h])
            cv2.polylines(image, [points.astype(np.int32)], False, (grey - 35,) * 3, 1)
        else:
            x, y = int(rng.uniform(0, w)), int(rng.uniform(0, h))
            pw, ph = int(rng.uniform(10, 50)), int(rng.uniform(10, 40))
            shade = grey + float(rng.uniform(-25, 15))
            cv2.rectangle(image, (x, y), (x + pw, y + ph), (shade, shade, shade), -1)
    return _to_u8(image)


def paint(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """Road marking paint: bright, slightly worn."""
    image = _colour_field((225, 228, 230), noise(rng, h, w, 6.0, 2), 12.0)
    _speckle(rng, image, 0.05, 40.0)
    return _to_u8(image)


def paving(rng: np.random.Generator, w: int, h: int, tile_px: int) -> np.ndarray:
    base = float(rng.uniform(120, 170))
    image = _colour_field((base, base + 3, base + 6), noise(rng, h, w, 10.0, 3), 8.0)
    ny, nx = h // tile_px + 1, w // tile_px + 1
    shades = rng.normal(0, 12, (ny, nx)).astype(np.float32)
    image += np.kron(shades, np.ones((tile_px, tile_px), np.float32))[:h, :w, None]
    image[::tile_px, :] -= 45
    image[:, ::tile_px] -= 45
    _speckle(rng, image, 0.02, 25.0)
    return _to_u8(image)


def grass(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    image = _colour_field((55, 105, 75), noise(rng, h, w, 16.0, 4), 22.0)
    image[..., 1] += 15 * noise(rng, h, w, 5.0, 2)
    for _ in range(int(w * h / 4000) + 1):
        centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        shade = float(rng.uniform(-40, 40))
        cv2.circle(image, centre, int(rng.uniform(2, 9)), (60 + shade, 100 + shade, 80 + shade), -1)
    return _to_u8(image)


def facade(rng: np.random.Generator, w: int, h: int, px_per_m: float) -> np.ndarray:
    """A building front: stone blocks or plaster, a window grid, a ground floor with shop windows and signs."""
    wall = _random_colour(rng, 70, 200)
    image = _colour_field(wall, noise(rng, h, w, 30.0, 3), 10.0)
    if rng.random() < 0.5:  # stone blocks with mortar lines
        row = max(3, int(0.3 * px_per_m))
        block = max(5, int(0.6 * px_per_m))
        image[::row, :] -= 40
        for r, y in enumerate(range(0, h, row)):
            offset = (block // 2) * (r % 2)
            image[y:y + row, offset::block] -= 40
    _speckle(rng, image, 0.01, 20.0)
    floor_px = int(3.0 * px_per_m)
    window_w, window_h = int(rng.uniform(0.9, 1.5) * px_per_m), int(rng.uniform(1.2, 1.7) * px_per_m)
    pitch = int(rng.uniform(2.2, 3.5) * px_per_m)
    frame_colour = _random_colour(rng, 150, 250)
    for top in range(floor_px + int(0.6 * px_per_m), h - window_h, floor_px):
        for left in range(int(0.7 * px_per_m), w - window_w, pitch):
            glass = float(rng.uniform(25, 90))
            cv2.rectangle(image, (left - 2, top - 2), (left + window_w + 2, top + window_h + 2), frame_colour, -1)
            cv2.rectangle(image, (left, top), (left + window_w, top + window_h), (glass + 20, glass + 8, glass), -1)
            cv2.line(image, (left + window_w // 2, top), (left + window_w // 2, top + window_h), frame_colour, 2)
            if rng.random() < 0.3:  # a curtain or reflection
                cv2.rectangle(image, (left + 3, top + 3), (left + window_w // 2 - 2, top + window_h // 2),
                              _random_colour(rng), -1)
    shop_top = int(0.8 * px_per_m)
    x = int(rng.uniform(0.3, 1.0) * px_per_m)
    while x < w - px_per_m:
        shop_w = int(rng.uniform(2.0, 4.5) * px_per_m)
        x1 = min(x + shop_w, w - 2)
        if rng.random() < 0.25:  # a door
            cv2.rectangle(image, (x, floor_px - int(2.2 * px_per_m)), (x + int(1.1 * px_per_m), floor_px),
                          _random_colour(rng, 20, 120), -1)
        else:
            glass = float(rng.uniform(20, 70))
            cv2.rectangle(image, (x, shop_top + int(0.7 * px_per_m)), (x1, floor_px - 3),
                          (glass + 15, glass + 5, glass), -1)
            sign_colour = _random_colour(rng)
            cv2.rectangle(image, (x, shop_top), (x1, shop_top + int(0.6 * px_per_m)), sign_colour, -1)
            text = tuple(255 - c for c in sign_colour)
            _glyphs(rng, image, x, shop_top, x1, shop_top + int(0.6 * px_per_m), text)  # type: ignore[arg-type]
        x = x1 + int(rng.uniform(0.4, 1.5) * px_per_m)
    return _to_u8(image)


def plain_wall(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    image = _colour_field(_random_colour(rng, 80, 190), noise(rng, h, w, 20.0, 3), 14.0)
    _speckle(rng, image, 0.02, 25.0)
    for _ in range(int(rng.integers(1, 4))):  # pipes, posters, stains
        x, y = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        cv2.rectangle(image, (x, y), (x + int(rng.uniform(5, 40)), y + int(rng.uniform(5, 60))),
                      _random_colour(rng), -1)
    return _to_u8(image)


def car_side(rng: np.random.Generator, w: int, h: int, body: tuple[int, int, int]) -> np.ndarray:
    image = _colour_field(body, noise(rng, h, w, 20.0, 2), 6.0)
    glass = float(rng.uniform(20, 60))
    top, bottom = int(0.08 * h), int(0.45 * h)
    cv2.rectangle(image, (int(0.18 * w), top), (int(0.85 * w), bottom), (glass + 10, glass + 5, glass), -1)
    cv2.line(image, (int(0.52 * w), top), (int(0.52 * w), int(0.85 * h)), (body[0] * 0.5,) * 3, 2)
    cv2.line(image, (int(0.05 * w), int(0.55 * h)), (int(0.95 * w), int(0.55 * h)), (body[0] * 0.6,) * 3, 1)
    radius = int(0.2 * h)
    for cx in (int(0.2 * w), int(0.8 * w)):
        cv2.circle(image, (cx, h - radius), radius, (20, 20, 20), -1)
        cv2.circle(image, (cx, h - radius), radius // 2, (170, 170, 170), -1)
        cv2.circle(image, (cx, h - radius), radius // 5, (60, 60, 60), -1)
    cv2.rectangle(image, (int(0.58 * w), int(0.5 * h)), (int(0.64 * w), int(0.54 * h)), (200, 200, 200), -1)
    return _to_u8(image)


def car_end(rng: np.random.Generator, w: int, h: int, body: tuple[int, int, int], front: bool) -> np.ndarray:
    image = _colour_field(body, noise(rng, h, w, 12.0, 2), 6.0)
    glass = float(rng.uniform(20, 60))
    cv2.rectangle(image, (int(0.12 * w), int(0.06 * h)), (int(0.88 * w), int(0.42 * h)), (glass + 10, glass, glass), -1)
    light = (220, 230, 240) if front else (40, 40, 200)
    for x0 in (int(0.05 * w), int(0.78 * w)):
        cv2.rectangle(image, (x0, int(0.5 * h)), (x0 + int(0.17 * w), int(0.62 * h)), light, -1)
    plate = (int(0.36 * w), int(0.68 * h), int(0.64 * w), int(0.8 * h))
    cv2.rectangle(image, plate[:2], plate[2:], (235, 235, 235), -1)
    _glyphs(rng, image, *plate, (20, 20, 20))
    if front:
        cv2.rectangle(image, (int(0.3 * w), int(0.5 * h)), (int(0.7 * w), int(0.62 * h)), (30, 30, 30), -1)
    cv2.rectangle(image, (0, int(0.86 * h)), (w, h), (25, 25, 25), -1)
    return _to_u8(image)


def roof(rng: np.random.Generator, w: int, h: int, body: tuple[int, int, int]) -> np.ndarray:
    image = _colour_field(body, noise(rng, h, w, 10.0, 2), 8.0)
    cv2.rectangle(image, (int(0.15 * w), int(0.2 * h)), (int(0.85 * w), int(0.5 * h)), (body[0] * 0.7,) * 3, 1)
    return _to_u8(image)


def advert_side(rng: np.random.Generator, w: int, h: int, px_per_m: float, bus: bool) -> np.ndarray:
    """A truck or bus side: big coloured shapes, text rows, (bus) a window band, wheels."""
    image = _colour_field(_random_colour(rng, 120, 240), noise(rng, h, w, 40.0, 3), 8.0)
    image_u8 = _to_u8(image)
    for _ in range(int(rng.integers(5, 10))):
        colour = _random_colour(rng)
        x, y = int(rng.uniform(0, w)), int(rng.uniform(0, 0.8 * h))
        size = int(rng.uniform(0.4, 1.6) * px_per_m)
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.circle(image_u8, (x, y), size // 2, colour, -1)
        elif kind == 1:
            cv2.rectangle(image_u8, (x, y), (x + size, y + size // 2), colour, -1)
        else:
            triangle = np.array([[x, y + size], [x + size, y + size], [x + size // 2, y]], np.int32)
            cv2.fillConvexPoly(image_u8, triangle, colour)
    for _ in range(int(rng.integers(2, 4))):
        x, y = int(rng.uniform(0, 0.6 * w)), int(rng.uniform(0.1, 0.7) * h)
        _glyphs(rng, image_u8, x, y, x + int(rng.uniform(2, 5) * px_per_m), y + int(0.4 * px_per_m),
                _random_colour(rng, 0, 80))
    if bus:
        glass = int(rng.uniform(25, 60))
        top, bottom = int(0.12 * h), int(0.45 * h)
        cv2.rectangle(image_u8, (int(0.02 * w), top), (int(0.98 * w), bottom), (glass + 10, glass, glass), -1)
        for x in range(int(0.02 * w), int(0.98 * w), int(1.3 * px_per_m)):
            cv2.line(image_u8, (x, top), (x, bottom), (200, 200, 200), 2)
    radius = int(0.5 * px_per_m)
    for cx in (int(0.12 * w), int(0.22 * w), int(0.85 * w)):
        cv2.circle(image_u8, (cx, h - radius), radius, (20, 20, 20), -1)
        cv2.circle(image_u8, (cx, h - radius), radius // 2, (150, 150, 150), -1)
    return image_u8


def truck_end(rng: np.random.Generator, w: int, h: int, front: bool) -> np.ndarray:
    image = _to_u8(_colour_field(_random_colour(rng, 100, 230), noise(rng, h, w, 15.0, 2), 8.0))
    if front:
        cv2.rectangle(image, (int(0.08 * w), int(0.1 * h)), (int(0.92 * w), int(0.4 * h)), (45, 35, 30), -1)
        cv2.rectangle(image, (int(0.25 * w), int(0.55 * h)), (int(0.75 * w), int(0.8 * h)), (40, 40, 40), -1)
    else:  # two doors with handles and hinges
        cv2.line(image, (w // 2, 0), (w // 2, h), (40, 40, 40), 2)
        for x in (int(0.42 * w), int(0.58 * w)):
            cv2.rectangle(image, (x - 2, int(0.3 * h)), (x + 2, int(0.7 * h)), (30, 30, 30), -1)
        for y in (int(0.15 * h), int(0.5 * h), int(0.85 * h)):
            for x in (int(0.05 * w), int(0.95 * w)):
                cv2.rectangle(image, (x - 4, y - 3), (x + 4, y + 3), (60, 60, 60), -1)
    plate = (int(0.4 * w), int(0.86 * h), int(0.6 * w), int(0.94 * h))
    cv2.rectangle(image, plate[:2], plate[2:], (235, 235, 235), -1)
    _glyphs(rng, image, *plate, (20, 20, 20))
    return image


def person(rng: np.random.Generator, w: int, h: int, side_view: bool) -> np.ndarray:
    """A pedestrian silhouette (BGRA): head, torso, legs in clothing colours; alpha outside the body = 0."""
    image = np.zeros((h, w, 4), np.uint8)
    skin = (int(rng.uniform(60, 140)), int(rng.uniform(100, 170)), int(rng.uniform(140, 220)), 255)
    shirt, trousers = _random_colour(rng) + (255,), _random_colour(rng, 10, 120) + (255,)
    cx = w // 2
    body_w = int(0.35 * w) if side_view else int(0.42 * w)
    cv2.circle(image, (cx, int(0.07 * h)), max(2, int(0.065 * h)), skin, -1)
    cv2.rectangle(image, (cx - body_w, int(0.14 * h)), (cx + body_w, int(0.5 * h)), shirt, -1)
    leg = max(2, body_w // 2)
    cv2.rectangle(image, (cx - body_w, int(0.5 * h)), (cx - body_w + 2 * leg - 1, h - 1), trousers, -1)
    cv2.rectangle(image, (cx + body_w - 2 * leg + 1, int(0.5 * h)), (cx + body_w, h - 1), trousers, -1)
    if rng.random() < 0.5:  # a bag: one more corner
        cv2.rectangle(image, (cx + body_w - 2, int(0.3 * h)), (min(w - 1, cx + body_w + leg), int(0.5 * h)),
                      _random_colour(rng) + (255,), -1)
    return image


def cyclist(rng: np.random.Generator, w: int, h: int, side_view: bool) -> np.ndarray:
    """A rider on a bicycle (BGRA), seen from the side (wheels) or from behind (narrow)."""
    image = np.zeros((h, w, 4), np.uint8)
    frame = _random_colour(rng) + (255,)
    shirt = _random_colour(rng) + (255,)
    if side_view:
        radius = int(0.2 * h)
        for cx in (int(0.22 * w), int(0.78 * w)):
            cv2.circle(image, (cx, h - radius - 1), radius, (20, 20, 20, 255), max(2, radius // 5))
        cv2.line(image, (int(0.22 * w), h - radius), (int(0.5 * w), int(0.55 * h)), frame, 3)
        cv2.line(image, (int(0.78 * w), h - radius), (int(0.5 * w), int(0.55 * h)), frame, 3)
        cv2.rectangle(image, (int(0.38 * w), int(0.15 * h)), (int(0.6 * w), int(0.55 * h)), shirt, -1)
        cv2.circle(image, (int(0.55 * w), int(0.09 * h)), max(2, int(0.07 * h)), (90, 130, 190, 255), -1)
    else:
        cv2.rectangle(image, (int(0.45 * w), int(0.55 * h)), (int(0.55 * w), h - 1), (20, 20, 20, 255), -1)
        cv2.rectangle(image, (int(0.2 * w), int(0.15 * h)), (int(0.8 * w), int(0.55 * h)), shirt, -1)
        cv2.circle(image, (w // 2, int(0.09 * h)), max(2, int(0.08 * h)), (90, 130, 190, 255), -1)
    return image


def metal(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    grey = float(rng.uniform(100, 170))
    image = _colour_field((grey, grey, grey + 5), noise(rng, h, w, 8.0, 2), 10.0)
    image[:, ::max(2, w // 3)] -= 30
    return _to_u8(image)


def sign(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A traffic or shop sign: border, a big symbol, text rows."""
    background = _random_colour(rng, 40, 240)
    image = np.empty((h, w, 3), np.uint8)
    image[:] = background
    border = tuple(255 - c for c in background)
    cv2.rectangle(image, (1, 1), (w - 2, h - 2), border, max(2, w // 15))
    kind = rng.integers(0, 3)
    if kind == 0:
        cv2.circle(image, (w // 2, h // 2), w // 4, border, -1)
    elif kind == 1:
        arrow = np.array([[w // 4, h // 2], [w // 2, h // 5], [3 * w // 4, h // 2]], np.int32)
        cv2.fillConvexPoly(image, arrow, border)
        cv2.rectangle(image, (2 * w // 5, h // 2), (3 * w // 5, 4 * h // 5), border, -1)
    else:
        for row in range(3):
            y = h // 5 + row * h // 4
            _glyphs(rng, image, w // 8, y, 7 * w // 8, y + h // 6, border)  # type: ignore[arg-type]
    return image


def guard_rail(rng: np.random.Generator, w: int, h: int, post_px: int) -> np.ndarray:
    """A W-beam rail: horizontal bands of shading (repetitive on purpose) and a bolt row per post."""
    rows = np.linspace(0, 3 * np.pi, h, dtype=np.float32)
    profile = 150 + 45 * np.sin(rows)
    image = np.repeat(profile[:, None], w, axis=1)[..., None].repeat(3, axis=2)
    image = image + 6 * noise(rng, h, w, 12.0, 2)[..., None]
    for x in range(post_px // 2, w, post_px):
        for y in (h // 3, 2 * h // 3):
            cv2.circle(image, (x, y), max(1, h // 12), (60, 60, 60), -1)
    return _to_u8(image)


def foliage(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A tree crown billboard (BGRA): clustered leafy blobs with holes."""
    image = np.zeros((h, w, 4), np.uint8)
    for _ in range(int(rng.integers(25, 45))):
        centre = (int(rng.normal(w / 2, w / 5)), int(rng.normal(h / 2, h / 5)))
        shade = int(rng.uniform(-30, 30))
        cv2.circle(image, centre, int(rng.uniform(w / 12, w / 6)), (40 + shade, 100 + shade, 50 + shade, 255), -1)
    return image
