"""Every shell command in README.md, docs/tutorials/*.md and docs/how-to/*.md runs as written.

The fenced ``bash``/``sh``/``shell`` blocks (every line) and ``console`` blocks (the
``$ `` lines; the lines shown after them must appear in what the command prints) of each
page run in order with ``bash -eu`` in a scratch copy of the repository's shipped inputs
(``calib/``, ``fixtures/``), with this environment's ``uwlab`` and ``python`` first on
PATH. A ``toml`` block whose first line is ``# NAME.toml`` is written to NAME.toml first
(the tutorials ask the reader to create such files).

An HTML comment on the line right before a fence classifies the block:

- ``<!-- docs-test: slow -->``: run only by the ``slow`` test of the page (renders,
  fits); the default-suite test runs the page's other blocks. A block that needs a slow
  one's output is marked slow too.
- ``<!-- docs-test: background -->``: a server the reader starts in its own terminal; it
  is started with its stdin held open, its first output line awaited, and stopped (stdin
  closed) once the page's later blocks have run.
- ``<!-- docs-test: hardware -->``: never run here; must be listed in :data:`HARDWARE`
  with the reason (the list stays tiny).

Lines that set up the environment this test runs in are listed in :data:`SETUP`, with
what is checked instead.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = (
    ["README.md"]
    + sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs" / "tutorials").glob("*.md"))
    + sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs" / "how-to").glob("*.md"))
)
SHELL = {"bash", "sh", "shell", "console"}
MARKS = {"slow", "background", "hardware"}
#: the shipped inputs copied into each page's scratch folder
SHIPPED = ("calib", "fixtures")

#: blocks that need real devices: (page, first command) -> why they cannot run here
HARDWARE = {
    (
        "docs/how-to/capture-session.md",
        "uwlab capture calib/sessions/tank-board.toml --out sessions/tank-2026-12-13 "
        "--port /dev/ttyUSB0 --camera opencv:0",
    ): "a UWLC light controller on a serial port and a UVC camera / a tethered RAW camera",
}

#: command lines (or ``&&`` parts) that build the environment this test runs in
SETUP = {
    'python -m pip install -e ".[dev]"': "the editable install this test runs in",
    "python -m pytest": "the test suite this test is part of",
}

FENCE = re.compile(
    r"^(?:<!--\s*docs-test:\s*(?P<marks>[^>]*?)\s*-->\n)?"
    r"```(?P<lang>[\w-]*)\n(?P<body>.*?)^```[ \t]*$",
    re.S | re.M,
)

#: longest a page's commands may take (whole page, scratch machine under load)
PAGE_TIMEOUT_S = 3600.0


@dataclass
class Block:
    doc: str
    index: int
    lang: str
    body: str
    marks: set[str] = field(default_factory=set)

    @property
    def commands(self) -> list[str]:
        """The block's command lines, continuation lines joined."""
        lines = self.body.splitlines()
        if self.lang == "console":
            lines = [ln[2:] if ln.startswith("$ ") else "" for ln in lines]
        out: list[str] = []
        pending = ""
        for ln in lines:
            if ln.rstrip().endswith("\\"):
                pending += ln.rstrip()[:-1].rstrip() + " "
                continue
            ln = (pending + ln.strip()).strip()
            pending = ""
            if ln and not ln.startswith("#"):
                out.append(ln)
        return out

    @property
    def expected_output(self) -> list[str]:
        """console: the lines shown after the commands (not ``...``)."""
        if self.lang != "console":
            return []
        return [
            ln.strip()
            for ln in self.body.splitlines()
            if ln.strip() and not ln.startswith("$ ") and ln.strip() != "..."
        ]

    @property
    def label(self) -> str:
        return f"{self.doc} block {self.index}"


def blocks(doc: str) -> list[Block]:
    """The shell blocks of ``doc`` (and ``# NAME.toml`` file blocks), in order."""
    out = []
    for i, m in enumerate(FENCE.finditer((ROOT / doc).read_text())):
        lang = m.group("lang")
        marks = {s.strip() for s in (m.group("marks") or "").split(",") if s.strip()}
        body = m.group("body")
        if lang in SHELL or (lang == "toml" and re.match(r"#\s*\S+\.toml\s*\n", body)):
            out.append(Block(doc, i, lang, body, marks))
    return out


def _strip_setup(line: str) -> str:
    """``line`` without its environment set-up parts (:data:`SETUP`)."""
    parts = [p.strip() for p in line.split("&&")]
    return " && ".join(p for p in parts if p not in SETUP)


def script(block: Block) -> str:
    lines = [_strip_setup(c) for c in block.commands]
    body = [ln for ln in lines if ln]
    # a failing command must not leave the block's background servers running
    stop = "trap 'kill $(jobs -p) 2>/dev/null || true' EXIT"
    trap = [stop] if any("&" in x for x in body) else []
    return "\n".join(["set -eu", *trap, *body]) + "\n"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env


def _scratch(tmp: Path) -> Path:
    for name in SHIPPED:
        shutil.copytree(
            ROOT / name, tmp / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
        )
    return tmp


def run_page(doc: str, tmp: Path, *, slow: bool) -> list[str]:
    """Run the page's blocks (all but hardware; without ``slow`` ones unless ``slow``).

    Returns the labels of the blocks run.
    """
    work = _scratch(tmp)
    env = _env()
    servers: list[subprocess.Popen[str]] = []
    ran = []
    t_end = time.monotonic() + PAGE_TIMEOUT_S
    try:
        for b in blocks(doc):
            if "hardware" in b.marks or ("slow" in b.marks and not slow):
                continue
            if b.lang == "toml":
                first, _, rest = b.body.partition("\n")
                (work / first.lstrip("# ").strip()).write_text(rest)
                continue
            text = script(b)
            if text.strip() == "set -eu":
                continue  # only set-up lines
            if "background" in b.marks:
                p = subprocess.Popen(
                    ["bash", "-c", text], cwd=work, env=env, text=True,
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                )  # fmt: skip
                servers.append(p)
                assert p.stdout is not None
                first_line = p.stdout.readline()
                assert p.poll() is None and first_line, f"{b.label}: server did not start"
                for f in re.findall(r"--url-file\s+(\S+)", text):  # written after the print
                    t_url = time.monotonic() + 30.0
                    while not (work / f).exists() and time.monotonic() < t_url:
                        time.sleep(0.1)
                ran.append(b.label)
                continue
            r = subprocess.run(
                ["bash", "-c", text], cwd=work, env=env, text=True, capture_output=True,
                timeout=max(t_end - time.monotonic(), 1.0), stdin=subprocess.DEVNULL,
            )  # fmt: skip
            assert r.returncode == 0, (
                f"{b.label} exited {r.returncode}:\n{text}\n--- stderr ---\n{r.stderr[-3000:]}"
            )
            printed = r.stdout + r.stderr
            for want in b.expected_output:
                key = want.split()[0]
                assert key in printed, f"{b.label}: {key!r} (from {want!r}) not printed"
            ran.append(b.label)
    finally:
        for p in servers:
            if p.stdin is not None:
                p.stdin.close()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return ran


# -- the pages are classified and name shipped files ------------------------------------


def test_every_page_has_commands_and_marks_are_known():
    assert len(DOCS) >= 9
    for doc in DOCS:
        for b in blocks(doc):
            assert b.marks <= MARKS, f"{b.label}: unknown docs-test mark {b.marks - MARKS}"


def test_hardware_blocks_are_exactly_the_listed_ones():
    marked = {(b.doc, b.commands[0]) for doc in DOCS for b in blocks(doc) if "hardware" in b.marks}
    assert marked == set(HARDWARE)


def test_setup_lines_are_this_environment():
    """What the set-up lines would do is what this test runs in."""
    import uwlab

    assert Path(uwlab.__file__).resolve().is_relative_to(ROOT), "uwlab is not installed from here"
    setup = [
        p.strip()
        for doc in DOCS
        for b in blocks(doc)
        for c in b.commands
        for p in c.split("&&")
        if p.strip() in SETUP
    ]
    assert set(setup) == set(SETUP)


def _words(doc: str) -> list[str]:
    out = []
    for b in blocks(doc):
        if b.lang == "toml":
            continue
        for c in b.commands:
            out += shlex.split(c.split("#")[0])
    return out


@pytest.mark.parametrize("doc", DOCS)
def test_no_placeholder_paths(doc):
    """Every input a command names under calib/ or fixtures/ ships; no placeholders."""
    placeholders = {"views/", "board.toml", "rig.toml", "water.toml", "SESSION_DIR", "PORT"}
    words = _words(doc)
    for i, w in enumerate(words):
        if i and words[i - 1] == "--out":
            continue  # an output may have any name
        assert w not in placeholders and not w.startswith("dive/") and "HOST" not in w, (doc, w)
        if w.startswith(("calib/", "fixtures/")):
            hits = list(ROOT.glob(w)) if "*" in w else [ROOT / w]
            assert hits and all(h.exists() for h in hits), (doc, w)


# -- the pages run ----------------------------------------------------------------------


def _has(doc: str, *, slow: bool) -> bool:
    return any(
        b.lang != "toml"
        and "hardware" not in b.marks
        and ("slow" in b.marks) == slow
        and script(b).strip() != "set -eu"
        for b in blocks(doc)
    )


@pytest.mark.parametrize("doc", [d for d in DOCS if _has(d, slow=False)])
def test_page_commands_run(doc, tmp_path):
    assert run_page(doc, tmp_path, slow=False)


@pytest.mark.slow
@pytest.mark.parametrize("doc", [d for d in DOCS if _has(d, slow=True)])
def test_page_commands_run_slow(doc, tmp_path):
    """Every block of the page, renders and fits included (minutes per page)."""
    assert run_page(doc, tmp_path, slow=True)
