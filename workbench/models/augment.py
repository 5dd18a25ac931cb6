"""Training augmentation: photometric jitter and a random flip / scale / crop, the image
warped by kornia and the boxes moved by the same affine matrix.

Shapes: images (B, 3, H, W) float in [0, 1]; boxes per image (N, 4) x1, y1, x2, y2 in the
workbench pixel convention (pixel centres at integers). The matrices map input pixel
centres to output pixel centres, as cv2.warpAffine and kornia's warp_affine with
align_corners=True, so one matrix is exact for both the image and the box edges.

Randomness comes from an explicit torch.Generator (seeded per epoch by the trainer), never
from the global RNG, so a resumed run draws what an uninterrupted one would have drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class AugmentConfig:
    """Rates and ranges of the augmentation; ``enabled=False`` turns all of it off."""

    enabled: bool = True
    flip: float = 0.5  # probability of a horizontal flip
    scale: tuple[float, float] = (0.7, 1.4)  # zoom range (log-uniform)
    brightness: float = 0.2  # additive, +- this
    contrast: float = 0.25  # multiplicative, 1 +- this
    saturation: float = 0.3
    hue: float = 0.0  # radians / pi, +- this (0 skips it: kornia's hue costs 4x the rest)
    min_visible: float = 0.4  # a box cut by the crop stays when this fraction of it remains
    min_size: float = 3.0  # pixels; smaller boxes are dropped


def sample_affine(
    batch: int,
    in_size: tuple[int, int],
    out_size: tuple[int, int],
    config: AugmentConfig,
    generator: torch.Generator,
) -> torch.Tensor:
    """Random flip, zoom and crop position per image -> (B, 2, 3) float64 matrices mapping
    input pixel centres to output pixel centres.

    in_size, out_size: (height, width). The zoomed image's position is uniform over the
    positions between its two extreme alignments with the output (crop or pad).
    """
    h_in, w_in = in_size
    h_out, w_out = out_size
    lo, hi = torch.log(torch.tensor(config.scale, dtype=torch.float64))
    u = torch.rand(batch, 4, generator=generator, dtype=torch.float64)
    s = torch.exp(lo + (hi - lo) * u[:, 0])
    flip = u[:, 1] < config.flip
    # In corner coordinates (pixel edges at integers): X' = a X + t.
    a_x = torch.where(flip, -s, s)
    free_x, free_y = w_out - s * w_in, h_out - s * h_in
    t_x, t_y = free_x * u[:, 2], free_y * u[:, 3]
    t_x = torch.where(flip, t_x + s * w_in, t_x)
    return corner_to_centre_affine(a_x, s, t_x, t_y)


def corner_to_centre_affine(a_x, a_y, t_x, t_y) -> torch.Tensor:
    """X' = a X + t in corner coordinates -> the (B, 2, 3) matrix on pixel centres
    (u' + 0.5 = a (u + 0.5) + t)."""
    m = torch.zeros(len(a_x), 2, 3, dtype=torch.float64)
    m[:, 0, 0], m[:, 1, 1] = a_x, a_y
    m[:, 0, 2] = 0.5 * a_x + t_x - 0.5
    m[:, 1, 2] = 0.5 * a_y + t_y - 0.5
    return m


def warp_boxes(
    boxes: torch.Tensor,
    matrix: torch.Tensor,
    out_size: tuple[int, int],
    min_visible: float = 0.4,
    min_size: float = 3.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Boxes under an axis-aligned affine (flip, scale, shift), clipped to the output.

    Args:
        boxes: (N, 4); matrix: (2, 3) without rotation or shear.
    Returns:
        boxes (K, 4) kept, and (N,) bool: which input boxes were kept (at least
        ``min_visible`` of the warped box inside the output, both sides >= ``min_size``).
    """
    m = matrix.to(boxes.dtype)
    xs = boxes[:, [0, 2]] * m[0, 0] + m[0, 2]
    ys = boxes[:, [1, 3]] * m[1, 1] + m[1, 2]
    # Edges sit half a pixel from the centres: move them with the scale, not the shift.
    warped = torch.stack(
        [xs.min(1).values, ys.min(1).values, xs.max(1).values, ys.max(1).values], dim=1
    )
    h, w = out_size
    clipped = torch.stack(
        [
            warped[:, 0].clamp(-0.5, w - 0.5),
            warped[:, 1].clamp(-0.5, h - 0.5),
            warped[:, 2].clamp(-0.5, w - 0.5),
            warped[:, 3].clamp(-0.5, h - 0.5),
        ],
        dim=1,
    )
    area = (warped[:, 2] - warped[:, 0]) * (warped[:, 3] - warped[:, 1])
    sides = clipped[:, 2:] - clipped[:, :2]
    kept_area = sides[:, 0].clamp(min=0) * sides[:, 1].clamp(min=0)
    keep = (kept_area >= min_visible * area) & (sides >= min_size).all(1)
    return clipped[keep], keep


def photometric(images: torch.Tensor, config: AugmentConfig, generator: torch.Generator):
    """Brightness, contrast, saturation and hue jitter (kornia.enhance), per image factors
    drawn from ``generator``. (B, 3, H, W) -> (B, 3, H, W) in [0, 1]."""
    # heavy: loaded on first use, so importing this module stays cheap
    import kornia.enhance as enhance

    b = len(images)
    u = torch.rand(b, 4, generator=generator, dtype=torch.float32) * 2 - 1
    out = enhance.adjust_brightness(images, u[:, 0] * config.brightness)
    out = enhance.adjust_contrast(out, 1 + u[:, 1] * config.contrast)
    out = enhance.adjust_saturation(out, 1 + u[:, 2] * config.saturation)
    if config.hue > 0:
        out = enhance.adjust_hue(out, u[:, 3] * config.hue * torch.pi)
    return out.clamp(0, 1)


def augment_images(
    images: torch.Tensor, out_size: tuple[int, int], config: AugmentConfig, generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """The image half of the augmentation: (B, 3, H, W) -> (B, 3, out_h, out_w) zoomed,
    cropped and colour-jittered, and the (B, 2, 3) matrices that moved them (apply them to
    the targets)."""
    # heavy: loaded on first use, so importing this module stays cheap
    from kornia.geometry.transform import warp_affine

    matrices = sample_affine(len(images), tuple(images.shape[-2:]), out_size, config, generator)
    warped = warp_affine(
        images, matrices.to(images.dtype), out_size, mode="bilinear", align_corners=True
    )
    return photometric(warped, config, generator), matrices


def augment_batch(
    images: torch.Tensor,
    boxes: list[torch.Tensor],
    classes: list[torch.Tensor],
    out_size: tuple[int, int],
    config: AugmentConfig,
    generator: torch.Generator,
):
    """Augment a batch: (B, 3, H, W) images with their boxes (N_i, 4) and classes (N_i,) ->
    (B, 3, out_h, out_w) images and the boxes and classes that stay in view."""
    warped, matrices = augment_images(images, out_size, config, generator)
    out_boxes, out_classes = [], []
    for b in range(len(images)):
        kept_boxes, keep = warp_boxes(
            boxes[b], matrices[b], out_size, config.min_visible, config.min_size
        )
        out_boxes.append(kept_boxes)
        out_classes.append(classes[b][keep])
    return warped, out_boxes, out_classes
