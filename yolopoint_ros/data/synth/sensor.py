"""What a camera adds to the ideal render: optics blur, slow exposure (gain) drift, sensor noise."""

from __future__ import annotations

import cv2
import numpy as np

BLUR_SIGMA_PX = 0.6
NOISE_SIGMA_DN = 2.0


def exposure_gains(rng: np.random.Generator, num_frames: int) -> np.ndarray:
    """N×2 gains (left, right camera): a slow drift of about ±15 % and a small fixed left/right mismatch."""
    k = np.arange(num_frames)
    phases = rng.uniform(0, 2 * np.pi, 2)
    drift = 1.0 + 0.1 * np.sin(2 * np.pi * k / 140 + phases[0]) + 0.05 * np.sin(2 * np.pi * k / 37 + phases[1])
    mismatch = 1.0 + float(rng.uniform(-0.03, 0.03))
    return np.stack([drift, drift * mismatch], axis=1)


class Sensor:
    """Noise for one image size: a bank of white Gaussian noise drawn once from the seed, cropped at a
    random offset per image (white noise shifted is still white noise, at the cost of a slice)."""

    def __init__(self, seed: int, width: int, height: int, margin: int = 64):
        rng = np.random.default_rng([seed, 4])
        self.width, self.height, self.margin = width, height, margin
        self._bank = NOISE_SIGMA_DN * rng.standard_normal((height + margin, width + margin, 4), dtype=np.float32)

    def _noise(self, rng: np.random.Generator, channels: int) -> np.ndarray:
        dy, dx, c = (int(v) for v in rng.integers(0, [self.margin, self.margin, 5 - channels]))
        crop = self._bank[dy:dy + self.height, dx:dx + self.width, c:c + channels]
        return crop[..., 0] if channels == 1 else crop

    def expose(self, clean_bgr: np.ndarray, gain: float, seed: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """(grey uint8 H×W, colour uint8 H×W×3) of one view; the two sensors get independent noise."""
        rng = np.random.default_rng(seed)
        blurred = cv2.GaussianBlur(clean_bgr, (0, 0), BLUR_SIGMA_PX)
        grey = cv2.cvtColor(blurred, cv2.COLOR_BGR2GRAY).astype(np.float32)
        grey *= gain
        grey += self._noise(rng, 1) + 0.5
        colour = blurred.astype(np.float32)
        colour *= gain
        colour += self._noise(rng, 3) + 0.5
        return _saturate(grey), _saturate(colour)


def _saturate(image: np.ndarray) -> np.ndarray:
    np.clip(image, 0, 255, out=image)
    return image.astype(np.uint8)
