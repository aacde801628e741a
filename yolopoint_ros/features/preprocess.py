"""Image -> YOLOPoint input: BGR float in [0,1], sides multiples of 32, and the map back to the original image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from yolopoint_ros.errors import InputError
from yolopoint_ros.features.yolopoint_config import RESIZE_MODES

ENCODINGS = ("mono8", "rgb8", "bgr8")
STRIDE = 32  # the network's coarsest stride: input sides must be multiples of it


@dataclass(frozen=True)
class ImageTransform:
    """Where a network input sits in its original image: input pixel (u, v) is original (u + offset_x, v + offset_y).

    Crop mode has positive offsets; pad mode has zero offsets and an input larger than the image.
    """

    original_hw: tuple[int, int]
    input_hw: tuple[int, int]
    offset_x: int
    offset_y: int

    @property
    def valid_hw(self) -> tuple[int, int]:
        """Height and width of the input region that holds image pixels (the rest is padding)."""
        return (min(self.input_hw[0], self.original_hw[0] - self.offset_y),
                min(self.input_hw[1], self.original_hw[1] - self.offset_x))

    def keypoints_to_original(self, keypoints_px: torch.Tensor) -> torch.Tensor:
        """N×2 (u, v) input pixels -> original-image pixels."""
        return keypoints_px + keypoints_px.new_tensor([self.offset_x, self.offset_y])

    def boxes_to_original(self, boxes: torch.Tensor) -> torch.Tensor:
        """M×6 boxes (x_min, y_min, x_max, y_max, score, class_id) -> original pixels, clipped to the image.

        Boxes left with no area (they lay in the padding) are dropped.
        """
        h, w = self.original_hw
        corners = boxes[:, :4] + boxes.new_tensor([self.offset_x, self.offset_y] * 2)
        corners[:, 0::2] = corners[:, 0::2].clamp(0, w)
        corners[:, 1::2] = corners[:, 1::2].clamp(0, h)
        mapped = torch.cat((corners, boxes[:, 4:]), dim=1)
        return mapped[(corners[:, 2] > corners[:, 0]) & (corners[:, 3] > corners[:, 1])]


def plan_input(height: int, width: int, resize_mode: str = "crop") -> ImageTransform:
    """The input size and offsets for an image of height×width.

    'crop' is the official demo's centre crop: the excess over a multiple of 32 is cut from both sides,
    the odd pixel on the top/left (ceil), so KITTI 376×1241 -> 352×1216 at offsets x 13, y 12.
    """
    if height < STRIDE or width < STRIDE:
        raise InputError(
            f"image {width}×{height} (w×h) is smaller than YOLOPoint's {STRIDE}×{STRIDE} minimum (its stride): "
            f"use a camera mode or upscale to at least {STRIDE} px per side"
        )
    if resize_mode == "crop":
        input_h, input_w = height // STRIDE * STRIDE, width // STRIDE * STRIDE
        offset_y, offset_x = -(-(height - input_h) // 2), -(-(width - input_w) // 2)
    elif resize_mode == "pad":
        input_h, input_w = -(-height // STRIDE) * STRIDE, -(-width // STRIDE) * STRIDE
        offset_y = offset_x = 0
    else:
        raise InputError(f"resize_mode {resize_mode!r} is unknown: use one of {', '.join(RESIZE_MODES)}")
    return ImageTransform((height, width), (input_h, input_w), offset_x, offset_y)


def frontend_encoding(image: np.ndarray) -> str:
    """The encoding of an image handed to a Frontend: 'mono8' for H×W (or H×W×1), else 'bgr8'."""
    shape = getattr(image, "shape", ())
    return "mono8" if len(shape) == 2 or (len(shape) == 3 and shape[2] == 1) else "bgr8"


def check_image(image: np.ndarray, encoding: str) -> None:
    """Raise InputError unless `image` is uint8 H×W (mono8) or H×W×3 (rgb8/bgr8)."""
    if encoding not in ENCODINGS:
        raise InputError(f"image encoding {encoding!r} is not supported: convert to one of {', '.join(ENCODINGS)}")
    if not isinstance(image, np.ndarray):
        raise InputError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InputError(f"image dtype {image.dtype} is not supported: give uint8 pixels (8-bit {encoding})")
    expected = "H×W" if encoding == "mono8" else "H×W×3"
    mono_ok = image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1)
    if (encoding == "mono8" and not mono_ok) or (encoding != "mono8" and (image.ndim != 3 or image.shape[2] != 3)):
        raise InputError(f"image of shape {image.shape} does not fit encoding {encoding}: expected {expected}")


def preprocess(image: np.ndarray, encoding: str = "bgr8", resize_mode: str = "crop",
               device: str | torch.device = "cpu") -> tuple[torch.Tensor, ImageTransform]:
    """One image -> (1×C×H'×W' float BGR in [0,1] on `device`, its ImageTransform): C = 1 for mono8, which the
    network takes as that grey image in all three channels (model/network.py), else 3."""
    x, (transform,) = preprocess_batch([image], [encoding], resize_mode, device)
    return x, transform


def preprocess_batch(images: list[np.ndarray], encodings: list[str], resize_mode: str = "crop",
                     device: str | torch.device = "cpu") -> tuple[torch.Tensor, list[ImageTransform]]:
    """Images of one size (a stereo pair) -> one B×C×H'×W' batch and one ImageTransform per image.

    C = 1 when every image is mono8 (the network reads one channel as a grey image in all three), else 3 (mono
    images copied to each). Each image is copied into the batch (uint8 in, float out), then all are scaled.
    """
    if not images:
        raise InputError("no images given: pass at least one image")
    if len(encodings) != len(images):
        raise InputError(f"{len(images)} images but {len(encodings)} encodings: give one encoding per image")
    shapes = {tuple(im.shape[:2]) for im in images if isinstance(im, np.ndarray)}
    if len(shapes) > 1:
        raise InputError(f"images of different sizes {sorted(shapes)} cannot share a batch: pass one size per call")
    for image, encoding in zip(images, encodings, strict=True):
        check_image(image, encoding)
    transform = plan_input(images[0].shape[0], images[0].shape[1], resize_mode)
    (input_h, input_w), y0, x0 = transform.input_hw, transform.offset_y, transform.offset_x
    allocate = torch.zeros if resize_mode == "pad" else torch.empty  # pad mode: the padding stays 0
    channels = 1 if all(encoding == "mono8" for encoding in encodings) else 3
    batch = allocate((len(images), channels, input_h, input_w), dtype=torch.float32, device=device)
    for image, encoding, out in zip(images, encodings, batch, strict=True):
        if resize_mode == "crop":
            image = image[y0:y0 + input_h, x0:x0 + input_w]
        pixels = torch.from_numpy(np.ascontiguousarray(image)).to(device)  # uint8 travels: 4× less than float
        pixels = pixels.view(pixels.shape[0], pixels.shape[1], -1).permute(2, 0, 1)
        if encoding == "rgb8":
            pixels = pixels.flip(0)
        out[:, :pixels.shape[1], :pixels.shape[2]].copy_(pixels.expand(channels, -1, -1))
    # One division of the whole batch, the same numbers as one per image from uint8: 1.4 -> 0.9 ms a grey pair.
    return batch.div_(255.0), [transform] * len(images)
