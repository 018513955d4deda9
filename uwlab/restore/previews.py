"""Pictures of a restoration: the sRGB albedo preview and the input beside the albedo."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import SolverError
from uwlab.io.staged import StagedOutputs


def srgb_preview(albedo: NDArray[np.floating]) -> NDArray[np.uint8]:
    """sRGB-encoded 8-bit preview (H, W, 3) of a linear albedo in [0, 1]; NaN -> black."""
    x = np.nan_to_num(np.asarray(albedo, np.float64), nan=0.0)
    x = np.clip(x, 0.0, 1.0)
    if x.ndim == 2:
        x = x[..., None]
    if x.shape[2] == 1:
        x = np.repeat(x, 3, axis=2)
    elif x.shape[2] != 3:
        x = x[..., :3] if x.shape[2] > 3 else np.repeat(x.mean(axis=2, keepdims=True), 3, 2)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def stage_albedo(staged: StagedOutputs, name: str, arr: NDArray[np.float32], fmt: str) -> None:
    if fmt == "npy":
        staged.save_npy(name, arr)
        return
    import tifffile

    photometric = "rgb" if arr.shape[-1] == 3 else "minisblack"
    staged.write_with(name, lambda tmp: tifffile.imwrite(tmp, arr, photometric=photometric))


def png_bytes(name: str, rgb: NDArray[np.uint8]) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise SolverError(f"cannot encode {name}")
    return bytes(buf.tobytes())


def compare_image(
    radiance: NDArray[np.float32], saturated: NDArray[np.bool_], albedo: NDArray[np.float32]
) -> NDArray[np.uint8]:
    """The input (display rendering, saturated pixels marked) beside the restored albedo."""
    from uwlab.sensor.display import SATURATED_RGB, add_legend, display_rgb, side_by_side

    left, _ = display_rgb(np.nan_to_num(radiance, nan=0.0))
    sat = saturated.any(axis=-1) if saturated.ndim == 3 else saturated
    left[sat] = SATURATED_RGB
    left = add_legend(left, f"input (magenta = saturated, {int(sat.sum())} px)")
    right = srgb_preview(albedo)
    right[~np.isfinite(albedo).all(axis=-1)] = SATURATED_RGB
    right = add_legend(right, "restored albedo (sRGB; magenta = not restored)")
    return side_by_side(left, right)
