"""board.toml loader and board geometry, checked against OpenCV's own board drawing."""

from __future__ import annotations

import doctest
from pathlib import Path

import cv2
import numpy as np
import pytest

import uwlab.scene.board
from uwlab.errors import ConfigError
from uwlab.scene.board import (
    BLACK_SQUARE,
    MARKER_BLACK,
    MARKER_WHITE,
    OUTSIDE,
    WHITE_SQUARE,
    Board,
)
from uwlab.scene.board_file import load_board

ROOT = Path(__file__).resolve().parents[2]

GOOD = """schema = "uwlab.board/1"
type = "charuco"
squares = [7, 5]
square_m = 0.04
marker_m = 0.03
dictionary = "DICT_5X5_100"
legacy_pattern = false
albedo_white = [0.85, 0.8, 0.75]
albedo_black = [0.04, 0.05, 0.06]
"""

# boards whose marker cells are whole texels at 1000 and 2000 texels/m (4 mm cells)
COMMENSURATE = [
    ((5, 4), 0.04, 0.024, "DICT_4X4_50", False),
    ((5, 4), 0.04, 0.024, "DICT_4X4_50", True),  # even rows: legacy layout differs
    ((6, 6), 0.036, 0.028, "DICT_5X5_100", True),
    ((4, 3), 0.04, 0.032, "DICT_6X6_250", False),
]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "board.toml"
    p.write_text(text)
    return p


def test_load_good_and_sample_board(tmp_path: Path) -> None:
    b = load_board(write(tmp_path, GOOD))
    assert b.squares == (7, 5) and b.square_m == 0.04 and b.marker_m == 0.03
    assert b.albedo_white == (0.85, 0.8, 0.75) and b.n_channels == 3
    assert b.size_m == pytest.approx((0.28, 0.20))
    # the example board shipped in calib/ loads
    ex = load_board(ROOT / "calib" / "boards" / "charuco_7x5.toml")
    assert ex.dictionary == "DICT_5X5_100"
    # round trip through to_toml
    assert load_board(write(tmp_path, b.to_toml())) == b


@pytest.mark.parametrize(
    ("old", "new", "key", "shown"),
    [
        ('schema = "uwlab.board/1"', 'schema = "uwlab.board/2"', "schema", "uwlab.board/2"),
        ('type = "charuco"', 'type = "chessboard"', "type", "chessboard"),
        ("squares = [7, 5]", "squares = [7]", "squares", "[7]"),
        ("squares = [7, 5]", "squares = [7, 1]", "squares", "[7, 1]"),
        ("square_m = 0.04", "square_m = -0.04", "square_m", "-0.04"),
        ("marker_m = 0.03", "marker_m = 0.05", "marker_m", "0.05"),
        ('dictionary = "DICT_5X5_100"', 'dictionary = "DICT_5X5_99"', "dictionary", "DICT_5X5_99"),
        ('dictionary = "DICT_5X5_100"', 'dictionary = "DICT_4X4_50"\nsquares2 = 1', "squares2", ""),
        ("legacy_pattern = false", 'legacy_pattern = "no"', "legacy_pattern", "no"),
        (
            "albedo_white = [0.85, 0.8, 0.75]",
            "albedo_white = [1.2, 0.8, 0.75]",
            "albedo_white",
            "1.2",
        ),
        ("albedo_black = [0.04, 0.05, 0.06]", "albedo_black = [0.04, 0.05]", "albedo_black", "2"),
        ("albedo_black = [0.04, 0.05, 0.06]\n", "", "albedo_black", "missing"),
    ],
)
def test_load_errors_name_file_key_value(
    tmp_path: Path, old: str, new: str, key: str, shown: str
) -> None:
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_board(p)
    msg = str(info.value)
    assert str(p) in msg and key in msg and shown in msg
    assert info.value.exit_code == 2


def test_dictionary_too_small_for_board(tmp_path: Path) -> None:
    text = GOOD.replace("squares = [7, 5]", "squares = [12, 10]").replace(
        "DICT_5X5_100", "DICT_4X4_50"
    )
    with pytest.raises(ConfigError, match="DICT_4X4_50 has 50 markers.*needs 60"):
        load_board(write(tmp_path, text))


def test_legacy_pattern_defaults_false(tmp_path: Path) -> None:
    b = load_board(write(tmp_path, GOOD.replace("legacy_pattern = false\n", "")))
    assert b.legacy_pattern is False


@pytest.mark.parametrize("args", COMMENSURATE)
@pytest.mark.parametrize("density", [1000.0, 2000.0])
def test_texture_matches_cv2_generate_image_exactly(args, density: float) -> None:
    b = Board(*args, albedo_white=(1.0,), albedo_black=(0.0,))
    tex = b.render_texture(density)[..., 0]
    ref = b.cv2_board.generateImage(tex.shape[::-1], marginSize=0, borderBits=1) / 255.0
    assert tex.shape == ref.shape
    assert np.array_equal(tex, ref)


@pytest.mark.parametrize(
    "args",
    [((7, 5), 0.04, 0.03, "DICT_5X5_100", False), ((8, 6), 0.035, 0.026, "DICT_4X4_50", True)],
)
def test_texture_matches_cv2_up_to_rounding_at_edges(args) -> None:
    """Non-commensurate cells: cv2 rounds marker positions to whole pixels."""
    density = 3000.0
    b = Board(*args, albedo_white=(1.0,), albedo_black=(0.0,))
    tex = b.render_texture(density)[..., 0]
    ref = b.cv2_board.generateImage(tex.shape[::-1], marginSize=0, borderBits=1) / 255.0
    ht, wt = tex.shape
    yy, xx = np.mgrid[0:ht, 0:wt]
    d_texel = b.edge_distance((xx + 0.5) / density, (yy + 0.5) / density) * density
    bad = tex != ref
    assert bad.mean() < 0.02
    assert d_texel[bad].max() < 1.5  # every disagreement sits within 1.5 texels of an edge


def test_legacy_layout_differs_only_for_even_rows() -> None:
    for rows, differs in ((4, True), (5, False)):
        a = Board((5, rows), 0.04, 0.024, "DICT_4X4_50", False).render_texture(500)
        b = Board((5, rows), 0.04, 0.024, "DICT_4X4_50", True).render_texture(500)
        assert (not np.array_equal(a, b)) == differs


@pytest.mark.parametrize("legacy", [False, True])
def test_marker_cells_match_cv2_marker_images(legacy: bool) -> None:
    b = Board((6, 4), 0.04, 0.03, "DICT_6X6_250", legacy)
    n = b.marker_bits + 2
    obj = np.asarray(b.cv2_board.getObjPoints())
    ids = np.asarray(b.cv2_board.getIds()).ravel()
    cell = b.marker_m / n
    for k, mid in enumerate(ids):
        ref = b.cv2_dictionary.generateImageMarker(int(mid), n, borderBits=1) > 127
        x0, y0 = obj[k, 0, :2]
        jj, ii = np.mgrid[0:n, 0:n]
        cls = b.classify(x0 + (ii + 0.5) * cell, y0 + (jj + 0.5) * cell)
        assert np.array_equal(cls == MARKER_WHITE, ref)
        assert np.all(np.isin(cls, (MARKER_WHITE, MARKER_BLACK)))
        # the white margin between marker and square side
        assert (
            b.classify(x0 - 0.25 * (b.square_m - b.marker_m), y0 + 0.5 * b.marker_m) == WHITE_SQUARE
        )


def test_classes_of_squares_and_outside() -> None:
    b = Board((5, 4), 0.04, 0.024, "DICT_4X4_50", False)
    # new layout: square (0, 0) is black, (1, 0) carries marker 0
    assert b.classify(0.02, 0.02) == BLACK_SQUARE
    assert b.classify(0.045, 0.02) == WHITE_SQUARE
    assert b.classify(-0.001, 0.02) == OUTSIDE and b.classify(0.1, 0.161) == OUTSIDE
    bl = Board((5, 4), 0.04, 0.024, "DICT_4X4_50", True)
    assert bl.classify(0.004, 0.02) == WHITE_SQUARE  # legacy: first square light (margin)
    assert bl.classify(0.02, 0.02) in (MARKER_WHITE, MARKER_BLACK)
    alb = b.albedo([0.02, 0.045, -1.0], [0.02, 0.02, 0.0])
    assert np.allclose(alb[0], b.albedo_black) and np.allclose(alb[1], b.albedo_white)
    assert np.all(np.isnan(alb[2]))


def test_corners_are_inner_chessboard_corners() -> None:
    b = Board((5, 4), 0.04, 0.024, "DICT_4X4_50", False)
    c = b.corners()
    assert c.shape == (12, 2)
    assert np.allclose(c[0], (0.04, 0.04)) and np.allclose(c[-1], (0.16, 0.12))


def test_edge_distance_against_distance_transform() -> None:
    """Exact edge distance vs a brute-force distance transform of cv2's drawing."""
    b = Board((3, 2), 0.04, 0.028, "DICT_4X4_50", True)
    density = 6000.0  # 1/6 mm texels
    img = b.cv2_board.generateImage((720, 480), marginSize=0, borderBits=1)
    white = np.pad((img > 127).astype(np.uint8), 1)  # outside the board counts as 'other'
    black = np.pad((img <= 127).astype(np.uint8), 1)
    dw = cv2.distanceTransform(white, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    db = cv2.distanceTransform(black, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    brute = np.where(img > 127, dw, db) - 0.5  # texel centre to texel edge
    rng = np.random.default_rng(4)
    r = rng.integers(0, 480, 4000)
    c = rng.integers(0, 720, 4000)
    mine = b.edge_distance((c + 0.5) / density, (r + 0.5) / density) * density
    assert np.max(np.abs(mine - brute[r, c])) < 1.0  # texels
    # outside: distance to the outline
    assert b.edge_distance(-0.01, 0.02) == pytest.approx(0.01)
    assert b.edge_distance(0.13, 0.09) == pytest.approx(np.hypot(0.01, 0.01))


def test_supersampled_texture_is_area_average() -> None:
    b = Board((5, 4), 0.04, 0.03, "DICT_5X5_100", False, (0.9, 0.5), (0.1, 0.05))
    coarse = b.render_texture(400, supersample=8)
    fine = b.cv2_board.generateImage((2000, 1600), marginSize=0, borderBits=1) > 127
    frac_white = fine.mean()
    expect = np.array([0.1, 0.05]) + frac_white * (np.array([0.9, 0.5]) - np.array([0.1, 0.05]))
    assert coarse.dtype == np.float32 and coarse.shape == (64, 80, 2)
    assert np.allclose(coarse.mean(axis=(0, 1)), expect, rtol=5e-3)
    assert coarse.min() >= 0.05 - 1e-6 and coarse.max() <= 0.9 + 1e-6


def test_board_docstring_examples() -> None:
    result = doctest.testmod(uwlab.scene.board, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
