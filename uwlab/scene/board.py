"""ChArUco target of known geometry and reflectance: board geometry, albedo and texture.

The ``uwlab.board/1`` file reader is :mod:`uwlab.scene.board_file`.

Board frame (OpenCV's): origin at the outer corner of square (0, 0), +x along the
``squares[0]`` columns, +y along the ``squares[1]`` rows, z = x cross y (into the board, away
from a viewer who sees the printed side), metres. This is the frame of
``cv2.aruco.CharucoBoard.getChessboardCorners`` and of the pixels of
``board.generateImage`` (column = x, row = y), so a board texture maps onto a
:class:`uwlab.scene.Plane` with ``u_axis`` = board x and ``v_axis`` = board y.

Albedo classes (:data:`OUTSIDE`, :data:`WHITE_SQUARE`, :data:`BLACK_SQUARE`,
:data:`MARKER_BLACK`, :data:`MARKER_WHITE`) come from the board's own cv2 layout (marker
positions from ``getObjPoints``, which already follow ``legacy_pattern``) and from the
dictionary's bit patterns, so marker cells are exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError, InputError

SCHEMA = "uwlab.board/1"

#: albedo class codes returned by :meth:`Board.classify`
OUTSIDE = 0
WHITE_SQUARE = 1
BLACK_SQUARE = 2
MARKER_BLACK = 3
MARKER_WHITE = 4
CLASS_NAMES = {
    OUTSIDE: "outside",
    WHITE_SQUARE: "white_square",
    BLACK_SQUARE: "black_square",
    MARKER_BLACK: "marker_black",
    MARKER_WHITE: "marker_white",
}


def dictionary_names() -> list[str]:
    """Names of the predefined ArUco dictionaries of the installed OpenCV."""
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


@dataclass(frozen=True)
class Board:
    """A ChArUco board: geometry, marker dictionary and per-channel albedo.

    Parameters
    ----------
    squares : (int, int)
        Number of chessboard squares along x and y (squaresX, squaresY).
    square_m, marker_m : float
        Side of a chessboard square and of a marker [m], ``0 < marker_m < square_m``.
    dictionary : str
        A ``cv2.aruco`` predefined dictionary name, e.g. ``"DICT_5X5_100"``.
    legacy_pattern : bool
        OpenCV < 4.6 layout (differs from the current one when squaresY is even).
    albedo_white, albedo_black : (C,) array_like
        Reflectance of the light squares / marker bits and of the dark squares / marker
        cells, per channel, in [0, 1].

    Examples
    --------
    >>> b = Board((5, 4), 0.04, 0.028, "DICT_4X4_50")
    >>> b.classify([0.02], [0.02]).tolist() == [BLACK_SQUARE]
    True
    """

    squares: tuple[int, int]
    square_m: float
    marker_m: float
    dictionary: str
    legacy_pattern: bool = False
    albedo_white: tuple[float, ...] = (1.0, 1.0, 1.0)
    albedo_black: tuple[float, ...] = (0.0, 0.0, 0.0)
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        f = self.source
        try:
            sq = tuple(int(s) for s in self.squares)
        except (TypeError, ValueError):
            raise ConfigError(
                f"must be two integers, got {self.squares!r}", file=f, key="squares"
            ) from None
        if len(sq) != 2 or min(sq) < 2 or any(int(s) != s for s in self.squares):
            raise ConfigError(
                f"must be two integers >= 2, got {list(self.squares)!r}", file=f, key="squares"
            )
        object.__setattr__(self, "squares", (sq[0], sq[1]))
        for key in ("square_m", "marker_m"):
            val = getattr(self, key)
            if (
                isinstance(val, bool)
                or not isinstance(val, int | float)
                or not math.isfinite(val)
                or val <= 0
            ):
                raise ConfigError(f"must be a length > 0 in metres, got {val!r}", file=f, key=key)
            object.__setattr__(self, key, float(val))
        if not self.marker_m < self.square_m:
            raise ConfigError(
                f"must be smaller than square_m = {self.square_m}, got {self.marker_m}",
                file=f,
                key="marker_m",
            )
        if (
            not isinstance(self.dictionary, str)
            or not self.dictionary.startswith("DICT_")
            or not hasattr(cv2.aruco, self.dictionary)
        ):
            raise ConfigError(
                f"unknown cv2.aruco dictionary {self.dictionary!r} (e.g. DICT_5X5_100, "
                f"DICT_4X4_50, DICT_6X6_250, DICT_APRILTAG_36h11)",
                file=f,
                key="dictionary",
            )
        if not isinstance(self.legacy_pattern, bool):
            raise ConfigError(
                f"must be true or false, got {self.legacy_pattern!r}", file=f, key="legacy_pattern"
            )
        for key in ("albedo_white", "albedo_black"):
            val = getattr(self, key)
            try:
                arr = np.atleast_1d(np.asarray(val, dtype=np.float64))
            except (TypeError, ValueError):
                raise ConfigError(
                    f"must be a list of numbers, got {val!r}", file=f, key=key
                ) from None
            if arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr)):
                raise ConfigError(f"must be a list of numbers, got {val!r}", file=f, key=key)
            if np.any(arr < 0) or np.any(arr > 1):
                raise ConfigError(f"albedo must lie in [0, 1], got {arr.tolist()}", file=f, key=key)
            object.__setattr__(self, key, tuple(float(x) for x in arr))
        if len(self.albedo_white) != len(self.albedo_black):
            raise ConfigError(
                f"albedo_white has {len(self.albedo_white)} channels, albedo_black "
                f"{len(self.albedo_black)}",
                file=f,
                key="albedo_black",
            )
        n_needed = (sq[0] * sq[1]) // 2
        n_dict = int(self.cv2_dictionary.bytesList.shape[0])
        if n_dict < n_needed:
            raise ConfigError(
                f"{self.dictionary} has {n_dict} markers, a {sq[0]}x{sq[1]} board needs {n_needed}",
                file=f,
                key="dictionary",
            )

    # ------------------------------------------------------------------ cv2 objects
    @cached_property
    def cv2_dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    @cached_property
    def cv2_board(self) -> cv2.aruco.CharucoBoard:
        """The ``cv2.aruco.CharucoBoard`` (a fresh object would do; cached for speed)."""
        b = cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, self.cv2_dictionary)
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def detector(self) -> cv2.aruco.CharucoDetector:
        """A ``cv2.aruco.CharucoDetector`` for this board (sub-pixel marker refinement on)."""
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        cparams = cv2.aruco.CharucoParameters()
        cparams.tryRefineMarkers = True
        return cv2.aruco.CharucoDetector(self.cv2_board, cparams, params)

    # ------------------------------------------------------------------ geometry
    @property
    def n_channels(self) -> int:
        return len(self.albedo_white)

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent (width along x, height along y) [m]."""
        return (self.squares[0] * self.square_m, self.squares[1] * self.square_m)

    @property
    def marker_bits(self) -> int:
        """Bits per marker side (without the one-cell black border)."""
        return int(self.cv2_dictionary.markerSize)

    @property
    def n_markers(self) -> int:
        return int(len(self.cv2_board.getIds()))

    def corners(self) -> NDArray[np.float64]:
        """Board-plane coordinates (N, 2) [m] of the inner chessboard corners, by ChArUco id."""
        return np.asarray(self.cv2_board.getChessboardCorners(), dtype=np.float64)[:, :2]

    def corners3d(self) -> NDArray[np.float64]:
        """Board-frame points (N, 3) [m] of the inner chessboard corners (z = 0)."""
        return np.asarray(self.cv2_board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    @cached_property
    def _layout(self) -> dict[str, Any]:
        """Square colours and marker cell grids from the cv2 board itself."""
        sx, sy = self.squares
        sq = self.square_m
        obj = np.asarray(self.cv2_board.getObjPoints(), dtype=np.float64)  # (M, 4, 3)
        ids = np.asarray(self.cv2_board.getIds()).reshape(-1)
        nb = self.marker_bits
        cells = nb + 2
        square_class = np.full((sy, sx), BLACK_SQUARE, dtype=np.int8)
        # marker cell pattern per square (cells x cells), MARKER_BLACK / MARKER_WHITE
        marker_cells = np.zeros((sy, sx, cells, cells), dtype=np.int8)
        marker_origin = np.full((sy, sx, 2), np.nan)
        for k, mid in enumerate(ids):
            c0 = obj[k, 0, :2]  # top-left corner in board coordinates
            i = int(np.floor((c0[0] + 1e-9) / sq))
            j = int(np.floor((c0[1] + 1e-9) / sq))
            square_class[j, i] = WHITE_SQUARE
            bits = self.cv2_dictionary.getBitsFromByteList(
                self.cv2_dictionary.bytesList[int(mid) : int(mid) + 1], nb
            ).reshape(nb, nb)
            pat = np.full((cells, cells), MARKER_BLACK, dtype=np.int8)
            pat[1:-1, 1:-1] = np.where(bits > 0, MARKER_WHITE, MARKER_BLACK)
            marker_cells[j, i] = pat
            # the cv2 marker corner, snapped to the exact centred position
            marker_origin[j, i] = (
                i * sq + (sq - self.marker_m) / 2.0,
                j * sq + (sq - self.marker_m) / 2.0,
            )
            if np.max(np.abs(marker_origin[j, i] - c0)) > 1e-6 * sq + 1e-7:
                raise InputError(
                    f"unexpected cv2 marker position {c0.tolist()} in square ({i}, {j})"
                )
        return {
            "square_class": square_class,
            "marker_cells": marker_cells,
            "marker_origin": marker_origin,
            "cells": cells,
            "cell_m": self.marker_m / cells,
        }

    def _locate(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.intp],
        NDArray[np.intp],
    ]:
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        xa, ya = np.broadcast_arrays(xa, ya)
        w, h = self.size_m
        inside = (xa >= 0) & (xa <= w) & (ya >= 0) & (ya <= h)
        i = np.clip(
            np.floor(np.where(inside, xa, 0) / self.square_m).astype(np.intp),
            0,
            self.squares[0] - 1,
        )
        j = np.clip(
            np.floor(np.where(inside, ya, 0) / self.square_m).astype(np.intp),
            0,
            self.squares[1] - 1,
        )
        return xa, ya, inside, i, j

    def classify(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int8]:
        """Albedo class of board-plane points.

        Parameters
        ----------
        x, y : array_like
            Board coordinates [m] (broadcast together).

        Returns
        -------
        ndarray of int8, the broadcast shape
            :data:`OUTSIDE` (0), :data:`WHITE_SQUARE` (1), :data:`BLACK_SQUARE` (2),
            :data:`MARKER_BLACK` (3, marker border and 0-bits), :data:`MARKER_WHITE` (4).
        """
        xa, ya, inside, i, j = self._locate(x, y)
        lay = self._layout
        cls = lay["square_class"][j, i].copy()
        mo = lay["marker_origin"][j, i]
        with np.errstate(invalid="ignore"):
            lx = (xa - mo[..., 0]) / lay["cell_m"]
            ly = (ya - mo[..., 1]) / lay["cell_m"]
            n = lay["cells"]
            in_marker = (cls == WHITE_SQUARE) & (lx >= 0) & (lx < n) & (ly >= 0) & (ly < n)
        ci = np.clip(np.floor(np.nan_to_num(lx)).astype(np.intp), 0, n - 1)
        cj = np.clip(np.floor(np.nan_to_num(ly)).astype(np.intp), 0, n - 1)
        cells = lay["marker_cells"][j, i, cj, ci]
        cls = np.where(in_marker, cells, cls)
        return np.where(inside, cls, OUTSIDE).astype(np.int8)

    def albedo_of_class(self, cls: ArrayLike) -> NDArray[np.float64]:
        """Per-channel albedo (..., C) of class codes; NaN for :data:`OUTSIDE`."""
        c = np.asarray(cls)
        white = np.asarray(self.albedo_white)
        black = np.asarray(self.albedo_black)
        is_white = (c == WHITE_SQUARE) | (c == MARKER_WHITE)
        out = np.where(is_white[..., None], white, black)
        return np.where((c == OUTSIDE)[..., None], np.nan, out)

    def albedo(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Per-channel albedo (..., C) at board-plane points [m]; NaN outside the board."""
        return self.albedo_of_class(self.classify(x, y))

    def edge_distance(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Distance [m] from board-plane points to the nearest albedo edge.

        Edges are the square sides (every side of a ChArUco square separates black from
        white, the outline separates the board from whatever is beyond), the marker
        outlines and the cell boundaries inside a marker where the bit value changes.
        Points outside the board get their (positive) distance to the outline.

        Notes
        -----
        The nearest edge of a point always lies in its own square: a square's four
        sides are all edges and any point of a neighbouring square is farther than the
        shared side. Inside a marker the distance to the few bit-boundary segments is
        computed exactly (per marker, vectorised).
        """
        xa, ya, inside, i, j = self._locate(x, y)
        sq = self.square_m
        w, h = self.size_m
        shape = xa.shape
        xf = xa.reshape(-1)
        yf = ya.reshape(-1)
        ins = inside.reshape(-1)
        i_f = i.reshape(-1)
        j_f = j.reshape(-1)
        # distance to the own square's sides
        x0 = i_f * sq
        y0 = j_f * sq
        dist: NDArray[np.float64] = np.minimum.reduce(
            [xf - x0, x0 + sq - xf, yf - y0, y0 + sq - yf]
        )
        # outside: distance to the outline rectangle
        dx = np.maximum.reduce([-xf, np.zeros_like(xf), xf - w])
        dy = np.maximum.reduce([-yf, np.zeros_like(yf), yf - h])
        d_out = np.hypot(dx, dy)
        dist = np.where(ins, dist, d_out)
        lay = self._layout
        n = lay["cells"]
        cm = lay["cell_m"]
        white_sq = ins & (lay["square_class"][j_f, i_f] == WHITE_SQUARE)
        for jj, ii in zip(*np.nonzero(lay["square_class"] == WHITE_SQUARE), strict=True):
            sel = np.nonzero(white_sq & (i_f == ii) & (j_f == jj))[0]
            if sel.size == 0:
                continue
            mx, my = lay["marker_origin"][jj, ii]
            px = (xf[sel] - mx) / cm  # marker cell coordinates
            py = (yf[sel] - my) / cm
            # distance to the marker outline (inside or outside the marker square)
            ox = np.maximum.reduce([-px, np.zeros_like(px), px - n])
            oy = np.maximum.reduce([-py, np.zeros_like(py), py - n])
            outside_m = (ox > 0) | (oy > 0)
            inner = np.minimum.reduce([px, n - px, py, n - py])
            dm = np.asarray(np.where(outside_m, np.hypot(ox, oy), inner), np.float64)
            segs = _bit_edges(lay["marker_cells"][jj, ii])
            if segs.size and np.any(~outside_m):
                k = np.nonzero(~outside_m)[0]
                dm[k] = np.minimum(dm[k], _dist_to_segments(px[k], py[k], segs))
            dist[sel] = np.minimum(dist[sel], dm * cm)
        return dist.reshape(shape)

    # ------------------------------------------------------------------ texture
    def render_texture(
        self,
        texels_per_m: float,
        *,
        supersample: int = 1,
        dtype: type = np.float32,
    ) -> NDArray[np.floating[Any]]:
        """Albedo map (Ht, Wt, C) of the board, texel (0, 0) at the board origin.

        Parameters
        ----------
        texels_per_m : float
            Texel density [1/m]; Wt = round(width * texels_per_m), Ht likewise.
        supersample : int, optional
            Sub-samples per texel side; 1 = the class at the texel centre (same layout as
            ``cv2.aruco.CharucoBoard.generateImage``), > 1 = area-averaged albedo.
        dtype : numpy dtype, optional
            Output type (float32 by default).

        Returns
        -------
        (Ht, Wt, C) ndarray
            Columns run along board x, rows along board y, as the ``albedo_map`` of a
            :class:`uwlab.scene.Plane` with ``u_axis`` = board x, ``v_axis`` = board y.
        """
        if not (np.isfinite(texels_per_m) and texels_per_m > 0):
            raise InputError(f"`texels_per_m` must be > 0, got {texels_per_m}")
        if int(supersample) < 1:
            raise InputError(f"`supersample` must be >= 1, got {supersample}")
        w, h = self.size_m
        wt = max(1, int(round(w * texels_per_m)))
        ht = max(1, int(round(h * texels_per_m)))
        s = int(supersample)
        out = np.zeros((ht, wt, self.n_channels), dtype=np.float64)
        offs = (np.arange(s) + 0.5) / s
        rows_per_chunk = max(1, 2_000_000 // max(1, wt * s * s))
        for r0 in range(0, ht, rows_per_chunk):
            r1 = min(ht, r0 + rows_per_chunk)
            ys = ((np.arange(r0, r1)[:, None] + offs[None, :]).reshape(-1)) * (h / ht)
            xs = ((np.arange(wt)[:, None] + offs[None, :]).reshape(-1)) * (w / wt)
            cls = self.classify(xs[None, :], ys[:, None])
            alb = self.albedo_of_class(cls)  # (rows*s, wt*s, C)
            alb = alb.reshape(r1 - r0, s, wt, s, -1).mean(axis=(1, 3))
            out[r0:r1] = alb
        return out.astype(dtype)

    def generate_image(self, texels_per_m: float) -> NDArray[np.uint8]:
        """``cv2`` rendering (Ht, Wt) uint8 of the board at ``texels_per_m``, no margin."""
        w, h = self.size_m
        wt = max(1, int(round(w * texels_per_m)))
        ht = max(1, int(round(h * texels_per_m)))
        return np.asarray(self.cv2_board.generateImage((wt, ht), marginSize=0, borderBits=1))

    def to_toml(self) -> str:
        """The board as ``uwlab.board/1`` TOML text."""
        return (
            f'schema = "{SCHEMA}"\n'
            'type = "charuco"\n'
            f"squares = [{self.squares[0]}, {self.squares[1]}]\n"
            f"square_m = {self.square_m!r}\n"
            f"marker_m = {self.marker_m!r}\n"
            f'dictionary = "{self.dictionary}"\n'
            f"legacy_pattern = {'true' if self.legacy_pattern else 'false'}\n"
            f"albedo_white = {list(self.albedo_white)!r}\n"
            f"albedo_black = {list(self.albedo_black)!r}\n"
        )


def _bit_edges(pattern: NDArray[np.int8]) -> NDArray[np.float64]:
    """Segments (K, 4) = (x0, y0, x1, y1) in cell units between cells of different class."""
    n = pattern.shape[0]
    segs = []
    # vertical boundaries between column c-1 and c, at x = c
    diff_v = pattern[:, 1:] != pattern[:, :-1]
    for r, c in zip(*np.nonzero(diff_v), strict=True):
        segs.append((c + 1.0, float(r), c + 1.0, r + 1.0))
    diff_h = pattern[1:, :] != pattern[:-1, :]
    for r, c in zip(*np.nonzero(diff_h), strict=True):
        segs.append((float(c), r + 1.0, c + 1.0, r + 1.0))
    del n
    return np.asarray(segs, dtype=np.float64).reshape(-1, 4)


def _dist_to_segments(
    px: NDArray[np.float64], py: NDArray[np.float64], segs: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance of points to the nearest axis-aligned segment (all in the same units)."""
    out = np.full(px.shape, np.inf)
    chunk = max(1, 4_000_000 // max(1, segs.shape[0]))
    for a in range(0, px.size, chunk):
        x = px[a : a + chunk, None]
        y = py[a : a + chunk, None]
        xa, ya, xb, yb = (segs[None, :, k] for k in range(4))
        dx = np.maximum(np.maximum(xa - x, 0.0), x - xb)
        dy = np.maximum(np.maximum(ya - y, 0.0), y - yb)
        out[a : a + chunk] = np.min(np.hypot(dx, dy), axis=1)
    return out
