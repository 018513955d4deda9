"""Sensor model: radiance <-> digital numbers (noise, black level, flat field, Bayer), pixel I/O."""

from uwlab.sensor.inverse import DEMOSAIC_METHODS, cv2_bayer_code, demosaic, dn_to_radiance
from uwlab.sensor.io import (
    ImageInfo,
    load_radiance,
    read_image,
    write_float_tiff,
    write_png16,
)
from uwlab.sensor.model import (
    BAYER_PATTERNS,
    bayer_channel_index,
    dn_variance,
    expected_dn,
    expected_electrons,
    mosaic,
    radiance_to_dn,
)
from uwlab.sensor.params import SensorParams

__all__ = [
    "BAYER_PATTERNS",
    "DEMOSAIC_METHODS",
    "ImageInfo",
    "SensorParams",
    "bayer_channel_index",
    "cv2_bayer_code",
    "demosaic",
    "dn_to_radiance",
    "dn_variance",
    "expected_dn",
    "expected_electrons",
    "load_radiance",
    "mosaic",
    "radiance_to_dn",
    "read_image",
    "write_float_tiff",
    "write_png16",
]
