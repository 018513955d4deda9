"""Hostile input: every malformed file of every kind is a one-line error, exit status 2.

Property-based (hypothesis): from a valid file of each kind (scene, rig, water, board,
plan, nav.csv, depth map, texture) the strategies make malformed ones -- a number replaced
by a non-finite, huge or 400-digit one, a value replaced by another type or by arrays
nested thousands deep, invalid UTF-8, control bytes, binary junk, a truncation, a header
announcing a huge image -- and every loader must either return a valid object or raise an
error whose ``exit_code`` is 2 (ConfigError, InputError). Nothing else may escape
(RecursionError, UnicodeDecodeError, OverflowError, MemoryError, csv.Error ...), and the
classes of defect that can never be valid (non-finite, out of float range, too deep,
not UTF-8, binary) must be refused. Then the same through the CLI: exit 2, one line on
stderr, no output written.
"""

from __future__ import annotations

import math
import re
import struct
import time
import tracemalloc
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uwlab.cli.main import main
from uwlab.errors import UwlabError
from uwlab.io.limits import MAX_FRAMES, MAX_IMAGE_PIXELS, MAX_NESTING

# --------------------------------------------------------------------------- loaders
# One place that knows where each loader lives.


def _loaders() -> dict[str, Callable[[Path], Any]]:
    from uwlab.io.arrays import read_depth, read_texture
    from uwlab.restore.geometry import read_nav

    try:
        from uwlab.capture.plan import load_plan
        from uwlab.optics.water_toml import load_water
        from uwlab.scene.board_file import load_board
        from uwlab.scene.rig_toml import load_rig
        from uwlab.scene.scene_toml import load_scene
    except ImportError:  # before the module split of issue 8
        from uwlab.calibrate.board import load_board
        from uwlab.capture.session import load_plan

        from uwlab.scene import load_rig, load_scene, load_water

    return {
        "scene": load_scene,
        "rig": load_rig,
        "water": load_water,
        "board": load_board,
        "plan": load_plan,
        "nav": read_nav,
        "depth": read_depth,
        "texture": read_texture,
    }


RIG = """schema = "uwlab.rig/1"
[camera]
width = 32
height = 24
fx = 30.0
fy = 30.0
cx = 15.5
cy = 11.5
dist = [0.0, 0.0, 0.0, 0.0, 0.0]
[sensor]
black_level = 256
white_level = 16383
gain_e = 0.5
read_noise_dn = 2.0
k = [1.0e6, 1.2e6, 0.9e6]
exposure_s = 0.01
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "spot", beam_deg = 30.0, cutoff_deg = 45.0 }
[[lights]]
name = "starboard"
position = [0.25, 0.0, 0.0]
direction = [-0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "tabulated", angles_deg = [0.0, 30.0, 90.0], relative = [1.0, 0.5, 0.0] }
"""

WATER = """schema = "uwlab.water/1"
channels = ["R", "G", "B"]
absorption = [0.35, 0.08, 0.06]
scattering = [0.25, 0.27, 0.30]
phase = { model = "hg", g = 0.9 }
"""

SCENE = """schema = "uwlab.scene/1"
rig = "rig.toml"
water = "water.toml"
[[surfaces]]
type = "plane"
name = "wall"
center = [0.0, 0.0, 1.5]
u_axis = [1.0, 0.0, 0.0]
v_axis = [0.0, 1.0, 0.0]
size_m = [3.0, 2.0]
albedo = [0.5, 0.4, 0.3]
[[surfaces]]
type = "depth_map"
name = "floor"
depth = "depth.npy"
albedo_map = "texture.png"
"""

BOARD = """schema = "uwlab.board/1"
type = "charuco"
squares = [7, 5]
square_m = 0.04
marker_m = 0.03
dictionary = "DICT_5X5_100"
legacy_pattern = false
albedo_white = [0.85, 0.85, 0.85]
albedo_black = [0.04, 0.04, 0.04]
"""

PLAN = """schema = "uwlab.session/1"
name = "hostile"
rig = "rig.toml"
water = "water.toml"
board = "board.toml"
seed = 3
settle_timeout_s = 2.0
[lights]
port = 0
starboard = 1
[[steps]]
name = "near"
target = { rvec = [0.0, 0.0, 0.0], tvec = [-0.14, -0.10, 0.6] }
lights = [{ port = 1.0, starboard = 1.0 }, { port = 0.5, starboard = 0.0 }]
exposures_s = [0.002, 0.004]
repeats = 2
gain = 1.0
"""

NAV = "image,altitude_m,roll_deg,pitch_deg\nIMG_0.png,2.0,0,0\nIMG_1.png,2.5,3.0,-2.0\n"

TOML_KINDS = ("scene", "rig", "water", "board", "plan")
TEXTS = {"scene": SCENE, "rig": RIG, "water": WATER, "board": BOARD, "plan": PLAN, "nav": NAV}


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("hostile")
    for kind, text in TEXTS.items():
        name = "nav.csv" if kind == "nav" else f"{kind}.toml"
        (d / name).write_text(text)
    np.save(d / "depth.npy", np.full((24, 32), 3.0))
    tex = (np.arange(24 * 32 * 3) % 251).reshape(24, 32, 3).astype(np.uint8)
    cv2.imwrite(str(d / "texture.png"), tex)
    return d


def _load(kind: str, path: Path) -> Any:
    return _loaders()[kind](path)


def _assert_clean(kind: str, path: Path, *, must_fail: bool) -> Any:
    """Load; allowed outcomes: a value, or a UwlabError with exit code 2 and one line."""
    try:
        value = _load(kind, path)
    except UwlabError as exc:
        assert exc.exit_code == 2, f"{type(exc).__name__} has exit code {exc.exit_code}: {exc}"
        text = str(exc)
        assert text and "\n" not in text, f"error is not one line: {text!r}"
        assert len(text) < 1000, f"error message too long ({len(text)} chars)"
        return exc
    assert not must_fail, f"{kind}: malformed file accepted: {path.read_bytes()[:300]!r}"
    return value


def test_valid_files_load(base: Path) -> None:
    for kind in TOML_KINDS + ("nav",):
        name = "nav.csv" if kind == "nav" else f"{kind}.toml"
        value = _load(kind, base / name)
        assert not isinstance(value, Exception)
    assert _load("depth", base / "depth.npy").shape == (24, 32)
    assert _load("texture", base / "texture.png").shape == (24, 32, 3)


# --------------------------------------------------------------------------- strategies

_NUMBER = re.compile(r"(?<![\w.\"-])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?(?![\w.\"])")
_VALUE_LINE = re.compile(r"^(\s*[A-Za-z_][\w-]*\s*=\s*)(.+)$", re.M)

#: numbers no file may accept anywhere (not finite, or out of any physical range)
NEVER_VALID = (
    "inf",
    "-inf",
    "nan",
    "+nan",
    "1e308",
    "-1e308",
    "9" * 400,
    "-" + "9" * 400,
    "9" * 5000,
)
#: numbers that are valid somewhere and invalid elsewhere
SOMETIMES = ("0", "-1", "0.0", "1e-308", "1e15", "-1e15", "123456789", "1.0", "2", "4294967297")


@st.composite
def number_mutation(draw: st.DrawFn, kind: str) -> tuple[bytes, bool]:
    """One number of the file replaced; (new file, whether it can never be valid)."""
    text = TEXTS[kind]
    spots = [m.span() for m in _NUMBER.finditer(text) if not _in_string(text, m.start())]
    a, b = draw(st.sampled_from(spots))
    never = draw(st.booleans())
    new = draw(st.sampled_from(NEVER_VALID if never else SOMETIMES))
    return (text[:a] + new + text[b:]).encode(), never


def _in_string(text: str, pos: int) -> bool:
    line_start = text.rfind("\n", 0, pos) + 1
    return text.count('"', line_start, pos) % 2 == 1


@st.composite
def value_mutation(draw: st.DrawFn, kind: str) -> tuple[bytes, bool]:
    """The value of one ``key = value`` line replaced by another type or deep nesting."""
    text = TEXTS[kind]
    lines = list(_VALUE_LINE.finditer(text))
    m = draw(st.sampled_from(lines))
    choice = draw(st.integers(0, 7))
    depth = draw(st.sampled_from((MAX_NESTING + 1, 200, 1000, 3000)))
    replacement, never = {
        0: ("[" * depth + "1" + "]" * depth, True),
        1: ("{ a = " * depth + "1" + " }" * depth, True),
        2: ('"text"', False),
        3: ("true", False),
        4: ("[]", False),
        5: ("{}", False),
        6: ("[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]", False),
        7: ('"' + "x" * 5000 + '"', False),
    }[choice]
    return (text[: m.start(2)] + replacement + text[m.end(2) :]).encode(), never


@st.composite
def byte_mutation(draw: st.DrawFn, kind: str) -> tuple[bytes, bool]:
    """Invalid UTF-8, control bytes, binary junk or a truncation (always invalid but the last)."""
    data = TEXTS[kind].encode()
    pos = draw(st.integers(0, len(data)))
    choice = draw(st.integers(0, 4))
    if choice == 0:
        bad = draw(st.sampled_from((b"\xff", b"\xfe\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80")))
        return data[:pos] + bad + data[pos:], True
    if choice == 1:
        ctrl = draw(st.sampled_from((b"\x00", b"\x01", b"\x1b", b"\x7f", b"\x0b")))
        return data[:pos] + ctrl + data[pos:], True
    if choice == 2:
        junk = draw(st.binary(min_size=16, max_size=512))
        return b"\x89PNG\r\n\x1a\n\x00" + junk, True
    if choice == 3:
        return b"\x00" * draw(st.integers(1, 64)), True
    return data[:pos], False  # a truncation may still be a valid file


KIND = st.sampled_from(TOML_KINDS)


def _mutations(kind: str) -> st.SearchStrategy[tuple[bytes, bool]]:
    return st.one_of(number_mutation(kind), value_mutation(kind), byte_mutation(kind))


FAST = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@FAST
@given(data=st.data())
def test_malformed_toml_files_are_clean_errors(base: Path, data: st.DataObject) -> None:
    kind = data.draw(KIND, label="kind")
    content, never = data.draw(_mutations(kind), label="mutation")
    path = base / f"mutated.{kind}.toml"
    path.write_bytes(content)
    _assert_clean(kind, path, must_fail=never)


@st.composite
def nav_mutation(draw: st.DrawFn) -> tuple[bytes, bool]:
    text = NAV
    choice = draw(st.integers(0, 5))
    if choice == 0:
        value = draw(st.sampled_from(("inf", "nan", "-inf", "1e400", "-" + "9" * 400, "9" * 400)))
        cell = draw(st.sampled_from(("2.0", "3.0", "-2.0")))
        return text.replace(cell, value, 1).encode(), True
    if choice == 1:
        value = draw(st.sampled_from(("abc", "", "0", "-2", "1_0", "0x10", "90", "-90", "1e5")))
        cell = draw(st.sampled_from(("2.0", "3.0", "-2.0")))
        must = value in ("abc", "", "0x10", "1_0") or (cell == "2.0" and value in ("0", "-2"))
        return text.replace(cell, value, 1).encode(), must
    if choice == 2:
        raw = text.encode()
        pos = draw(st.integers(0, len(raw)))
        bad = draw(st.sampled_from((b"\xff", b"\x00", b"\xc3\x28", b"\x1b")))
        return raw[:pos] + bad + raw[pos:], True
    if choice == 3:
        return draw(st.binary(min_size=1, max_size=300)), False
    if choice == 4:
        return (text + "IMG_0.png,3.0,0,0\n").encode(), True  # listed twice, differently
    return (text.replace("pitch_deg", "pitch")).encode(), True


@FAST
@given(m=nav_mutation())
def test_malformed_nav_csv_is_a_clean_error(base: Path, m: tuple[bytes, bool]) -> None:
    content, must = m
    path = base / "mutated.nav.csv"
    path.write_bytes(content)
    _assert_clean("nav", path, must_fail=must)


def _png_header(width: int, height: int, bit_depth: int = 16, colour: int = 2) -> bytes:
    """A PNG signature and IHDR chunk (valid CRC) announcing ``width`` x ``height``."""
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk) & 0xFFFFFFFF)
    )


def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    header = repr({"descr": dtype, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (64 - (len(header) + 11) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header


@st.composite
def array_file(draw: st.DrawFn) -> tuple[str, bytes, bool]:
    """(suffix, content, must fail) for a depth map or texture file."""
    choice = draw(st.integers(0, 6))
    if choice == 0:  # header announcing a huge image, no pixels
        side = draw(st.sampled_from((20_000, 100_001, 1_000_000, 2**31 - 1)))
        return ".png", _png_header(side, side), True
    if choice == 1:
        side = draw(st.sampled_from((20_000, 1_000_000, 10**7)))
        return ".npy", _npy_header((side, side)), True
    if choice == 2:  # non-finite or junk values in a real array
        arr = np.full((24, 32), draw(st.sampled_from((np.nan, np.inf, -np.inf, -1.0, 1e308))))
        buf = _npy_header(arr.shape) + arr.astype("<f8").tobytes()
        return ".npy", buf, False  # NaN/+inf are "no surface" in depth maps
    if choice == 3:
        dtype = draw(st.sampled_from(("<c16", "|b1", "<i8", "|O", "<U3", "|V8")))
        return ".npy", _npy_header((24, 32), dtype) + b"\x00" * 64, True
    if choice == 4:
        shape = draw(st.sampled_from(((0, 0), (24, 32, 3, 2), (0,), (), (24, 0))))
        return ".npy", _npy_header(shape) + b"\x00" * 64, True
    if choice == 5:
        suffix = draw(st.sampled_from((".png", ".tif", ".npy")))
        return suffix, draw(st.binary(max_size=256)), True
    # a real PNG truncated
    ok, buf = cv2.imencode(".png", np.zeros((24, 32, 3), np.uint16))
    assert ok
    raw = buf.tobytes()
    return ".png", raw[: draw(st.integers(0, len(raw) - 1))], True


@FAST
@given(kind=st.sampled_from(("depth", "texture")), f=array_file())
def test_malformed_depth_and_texture_files(base: Path, kind: str, f: tuple[str, bytes, bool]):
    suffix, content, must = f
    path = base / f"mutated{suffix}"
    path.write_bytes(content)
    tracemalloc.start()
    try:
        _assert_clean(kind, path, must_fail=must)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20, f"reading a {len(content)}-byte file allocated {peak / 2**20:.0f} MiB"


# --------------------------------------------------------------------------- named cases
# The failures issue 13 measured, one by one.


def _write(base: Path, name: str, text: str | bytes) -> Path:
    p = base / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


@pytest.mark.parametrize("kind", TOML_KINDS)
def test_3000_deep_arrays_every_kind(base: Path, kind: str) -> None:
    text = TEXTS[kind] + "deep = " + "[" * 3000 + "]" * 3000 + "\n"
    err = _assert_clean(kind, _write(base, f"deep.{kind}.toml", text), must_fail=True)
    assert "nested" in str(err)


def test_invalid_utf8_board(base: Path) -> None:
    p = _write(base, "utf8.board.toml", BOARD.encode().replace(b"charuco", b"char\xff\xfeuco"))
    err = _assert_clean("board", p, must_fail=True)
    assert "UTF-8" in str(err) and "utf8.board.toml" in str(err)


def test_400_digit_width(base: Path) -> None:
    p = _write(base, "wide.rig.toml", RIG.replace("width = 32", "width = " + "9" * 400))
    err = _assert_clean("rig", p, must_fail=True)
    assert "camera.width" in str(err)


@pytest.mark.parametrize(
    ("key", "value"),
    [("fx", "1e308"), ("fy", "1e308"), ("cx", "1e308"), ("fx", "1e-320"), ("fx", "1e15")],
)
def test_absurd_intrinsics(base: Path, key: str, value: str) -> None:
    text = re.sub(rf"^{key} = .*$", f"{key} = {value}", RIG, count=1, flags=re.M)
    err = _assert_clean("rig", _write(base, f"{key}.rig.toml", text), must_fail=True)
    assert f"camera.{key}" in str(err)


@pytest.mark.parametrize("side", [10**6, 30_000, 10_000])
def test_camera_size_bounded_before_allocating(base: Path, side: int) -> None:
    p = _write(base, "big.rig.toml", _huge_camera(side))
    t0 = time.perf_counter()
    tracemalloc.start()
    try:
        err = _assert_clean("rig", p, must_fail=side * side > MAX_IMAGE_PIXELS)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 5.0
    assert peak < 64 * 2**20
    if side * side > MAX_IMAGE_PIXELS:
        assert "MP" in str(err) or "<= 100000" in str(err), err


def test_water_coefficients_bounded(base: Path) -> None:
    for value in ("1e308", "1e15", "inf"):
        text = WATER.replace("scattering = [0.25", f"scattering = [{value}")
        err = _assert_clean("water", _write(base, "w.water.toml", text), must_fail=True)
        assert "scattering" in str(err)


def test_plan_frame_count_checked_while_expanding(base: Path) -> None:
    exps = ", ".join(f"{0.001 + i * 1e-6:.6f}" for i in range(1000))
    text = PLAN.replace("exposures_s = [0.002, 0.004]", f"exposures_s = [{exps}]").replace(
        "repeats = 2", "repeats = 10000"
    )  # 2 light settings x 1000 exposures x 10000 repeats = 2e7 frames
    p = _write(base, "huge.plan.toml", text)
    t0 = time.perf_counter()
    tracemalloc.start()
    try:
        err = _assert_clean("plan", p, must_fail=True)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(MAX_FRAMES) in str(err)
    assert peak < 64 * 2**20, f"expanding the plan allocated {peak / 2**20:.0f} MiB"
    assert time.perf_counter() - t0 < 5.0


def test_plan_400_digit_numbers(base: Path) -> None:
    for old, new in (("seed = 3", "seed = " + "9" * 400), ("port = 0", "port = " + "9" * 400)):
        p = _write(base, "num.plan.toml", PLAN.replace(old, new))
        _assert_clean("plan", p, must_fail=True)
    p = _write(base, "num.plan.toml", PLAN.replace("gain = 1.0", "gain = " + "9" * 400))
    assert "gain" in str(_assert_clean("plan", p, must_fail=True))


@pytest.mark.parametrize("pose", ["rvec = [1e308, 0.0, 0.0]", "tvec = [-0.14, 1e308, 0.6]"])
def test_plan_target_pose_bounded(base: Path, pose: str) -> None:
    part = pose.split(" ")[0]
    old = {"rvec": "rvec = [0.0, 0.0, 0.0]", "tvec": "tvec = [-0.14, -0.10, 0.6]"}[part]
    p = _write(base, "pose.plan.toml", PLAN.replace(old, pose))
    assert f"target.{part}" in str(_assert_clean("plan", p, must_fail=True))


def test_board_absurd_squares(base: Path) -> None:
    p = _write(base, "sq.board.toml", BOARD.replace("squares = [7, 5]", "squares = [100000, 5]"))
    assert "squares" in str(_assert_clean("board", p, must_fail=True))


def test_config_that_is_a_folder_or_device(base: Path) -> None:
    _assert_clean("rig", base, must_fail=True)
    _assert_clean("rig", Path("/dev/zero"), must_fail=True)


# --------------------------------------------------------------------------- through the CLI


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    code = main(argv)
    err = capsys.readouterr().err
    return code, [line for line in err.splitlines() if line.strip()]


def _scene_with(base: Path, tag: str, rig: bytes, water: bytes) -> Path:
    (base / f"rig.{tag}.toml").write_bytes(rig)
    (base / f"water.{tag}.toml").write_bytes(water)
    scene = SCENE.replace('"rig.toml"', f'"rig.{tag}.toml"').replace(
        '"water.toml"', f'"water.{tag}.toml"'
    )
    return _write(base, f"scene.{tag}.toml", scene)


def _huge_camera(side: int) -> str:
    return RIG.replace("width = 32", f"width = {side}").replace("height = 24", f"height = {side}")


CLI_CASES: dict[str, tuple[str | bytes, str]] = {
    "deep": (RIG + "deep = " + "[" * 3000 + "]" * 3000 + "\n", WATER),
    "wide": (RIG.replace("width = 32", "width = " + "9" * 400), WATER),
    "fx": (RIG.replace("fx = 30.0", "fx = 1e308"), WATER),
    "huge": (_huge_camera(1_000_000), WATER),
    "big": (_huge_camera(30_000), WATER),
    "scatter": (RIG, WATER.replace("scattering = [0.25", "scattering = [1e308")),
    "utf8": (RIG.encode().replace(b"port", b"p\xff\xfe", 1), WATER),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_simulate_exits_2_one_line_nothing_written(
    base: Path, case: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rig, water = CLI_CASES[case]
    rig_b = rig if isinstance(rig, bytes) else rig.encode()
    scene = _scene_with(base, case, rig_b, water.encode())
    out = base / f"out-{case}"
    t0 = time.perf_counter()
    code, lines = _cli(["simulate", str(scene), "--out", str(out), "--quiet"], capsys)
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith("uwlab simulate: error:"), lines
    assert not out.exists()
    assert time.perf_counter() - t0 < 10.0


def test_restore_and_capture_exit_2_on_hostile_files(
    base: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    deep = _write(base, "deep.rig.toml", RIG + "deep = " + "[" * 3000 + "]" * 3000 + "\n")
    out = base / "out-restore"
    code, lines = _cli(
        [
            "restore",
            str(base / "texture.png"),
            "--rig",
            str(deep),
            "--water",
            str(base / "water.toml"),
            "--nav",
            str(base / "nav.csv"),
            "--out",
            str(out),
        ],  # fmt: skip
        capsys,
    )
    assert code == 2 and len(lines) == 1 and not out.exists(), lines
    plan = _write(base, "deep.plan.toml", PLAN + "deep = " + "[" * 3000 + "]" * 3000 + "\n")
    code, lines = _cli(["capture", str(plan), "--dry-run"], capsys)
    assert code == 2 and len(lines) == 1, lines
    bad = _write(base, "bad.board.toml", BOARD.encode().replace(b"charuco", b"\xff\xfe"))
    plan = _write(base, "badboard.plan.toml", PLAN.replace('"board.toml"', f'"{bad.name}"'))
    code, lines = _cli(["capture", str(plan), "--dry-run"], capsys)
    assert code == 2 and len(lines) == 1 and "UTF-8" in lines[0], lines


def test_number_bound_messages_name_the_key(base: Path) -> None:
    text = RIG.replace("intensity = [20.0, 20.0, 20.0]", "intensity = [1e300, 20.0, 20.0]", 1)
    err = _assert_clean("rig", _write(base, "int.rig.toml", text), must_fail=True)
    assert "lights[0].intensity[0]" in str(err)
    assert math.isfinite(1e300)  # finite, yet out of any physical range
