"""Regenerate target.png, the albedo texture of the example tank scene.

The texture covers the 3.0 m x 2.0 m back wall at 5 mm per texel (600 x 400 texels),
stored as a linear 8-bit RGB PNG (value / 255 = albedo, no sRGB curve):

- background: grey albedo 0.30;
- centre: a 7 x 5 checkerboard of 0.10 m squares, albedo 0.85 / 0.05;
- below it: ten grey steps 0.05, 0.15, ..., 0.95 (0.10 m x 0.10 m each);
- above it: three colour patches (red, green, blue reflectors) of 0.15 m.

Run: ``python calib/examples/tank/make_target.py`` (writes next to this file).
"""

from pathlib import Path

import cv2
import numpy as np

TEXEL_M = 0.005
W, H = 600, 400  # texels along u (columns) and v (rows)


def texel(x_m: float) -> int:
    return int(round(x_m / TEXEL_M))


def make() -> np.ndarray:
    img = np.full((H, W, 3), 0.30)
    # checkerboard, 7 x 5 squares of 0.10 m, centred
    sq = texel(0.10)
    x0, y0 = W // 2 - 7 * sq // 2, H // 2 - 5 * sq // 2
    for j in range(5):
        for i in range(7):
            img[y0 + j * sq : y0 + (j + 1) * sq, x0 + i * sq : x0 + (i + 1) * sq] = (
                0.85 if (i + j) % 2 == 0 else 0.05
            )
    # grey steps below the board
    ys = y0 + 5 * sq + texel(0.05)
    xs = W // 2 - 5 * sq
    for k in range(10):
        img[ys : ys + sq, xs + k * sq : xs + (k + 1) * sq] = 0.05 + 0.10 * k
    # colour patches above the board
    p = texel(0.15)
    yc = y0 - texel(0.05) - p
    for k, rgb in enumerate([(0.7, 0.1, 0.1), (0.1, 0.6, 0.15), (0.1, 0.15, 0.7)]):
        xc = W // 2 + (k - 1) * texel(0.25) - p // 2
        img[yc : yc + p, xc : xc + p] = rgb
    return np.round(img * 255).astype(np.uint8)


if __name__ == "__main__":
    out = Path(__file__).with_name("target.png")
    rgb = make()
    cv2.imwrite(str(out), rgb[..., ::-1])  # OpenCV writes B, G, R
    print(f"wrote {out} ({rgb.shape[1]} x {rgb.shape[0]})")
