"""Display renderings (issue 11): exposure-normalised sRGB, saturated pixels marked."""

from __future__ import annotations

import numpy as np

from uwlab.sensor.display import SATURATED_RGB, add_legend, display_rgb, side_by_side, srgb_encode


def test_dim_14bit_data_become_a_visible_picture_and_saturation_is_marked():
    dn = np.full((30, 40, 3), 256 + 2000, np.uint16)  # 14-bit data, far below 65535
    dn[:, :20] = 256 + 1000
    dn[0:3, 0:4] = 16383  # saturated at the sensor's white level
    rgb, n_sat = display_rgb(dn, black_level=256, white_level=16383)
    assert rgb.dtype == np.uint8 and rgb.shape == (30, 40, 3)
    assert n_sat == 12
    assert np.all(rgb[0:3, 0:4] == SATURATED_RGB)
    assert rgb[10, 30, 1] == 255  # the brightest unsaturated signal is white
    # sRGB curve: half the signal is 0.5 linear -> 188 (not 128)
    assert rgb[10, 10, 1] == srgb_encode(0.5)
    assert abs(int(rgb[10, 10, 1]) - 188) <= 1


def test_legend_and_side_by_side():
    a = np.zeros((20, 30, 3), np.uint8)
    b = np.full((24, 10, 3), 9, np.uint8)
    with_legend = add_legend(a, "magenta = saturated")
    assert with_legend.shape[0] > 20 and with_legend.shape[1] == 30
    assert with_legend[20:].max() > 0  # text drawn
    both = side_by_side(a, b, gap=4)
    assert both.shape == (24, 44, 3) and np.all(both[:, 30:34] == 128)
