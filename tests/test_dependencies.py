"""Every third-party import in uwlab/, tests/ and bench/ is a declared dependency (issue 8).

The walk reads every ``import`` of the three trees (module level and inside functions),
maps each top-level module to its distribution (``importlib.metadata``, or :data:`KNOWN`
for one that is not installed here) and checks that pyproject.toml declares it: in
``dependencies`` for the package, in ``dependencies`` or an extra for tests and benchmarks.
Mitsuba (the ``reference`` extra) must stay optional: imported only inside a function.
"""

from __future__ import annotations

import ast
import functools
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module -> distribution for modules that may not be installed where the tests run
KNOWN = {"mitsuba": "mitsuba", "cv2": "opencv-contrib-python-headless", "serial": "pyserial"}

#: optional modules: only ever imported inside a function (the import is the guard)
OPTIONAL = {"mitsuba"}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> tuple[set[str], set[str]]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]

    def names(reqs: list[str]) -> set[str]:
        return {_norm(re.split(r"[\s<>=!~;\[]", r, maxsplit=1)[0]) for r in reqs}

    core = names(project["dependencies"])
    extras = set().union(*(names(v) for v in project["optional-dependencies"].values()))
    return core, core | extras


def _local_modules() -> set[str]:
    """Modules of the repository itself (test helpers, fixture scripts)."""
    return {p.stem for d in ("tests", "fixtures", "bench") for p in (ROOT / d).rglob("*.py")}


def _imports(tree: str) -> list[tuple[str, int, str, bool]]:
    """(file, line, top-level module, at module level) for every absolute import."""
    out = []
    for path in sorted((ROOT / tree).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        module = ast.parse(path.read_text(encoding="utf-8"))
        top = {id(n) for n in module.body}
        top |= {
            id(s)
            for n in module.body
            if isinstance(n, ast.If | ast.Try)
            for s in ast.walk(n)
            if isinstance(s, ast.Import | ast.ImportFrom)
        }
        for node in ast.walk(module):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            for m in mods:
                out.append((rel, node.lineno, m.split(".")[0], id(node) in top))
    return out


@functools.cache
def _installed() -> dict[str, list[str]]:
    return dict(metadata.packages_distributions())


def _distribution(module: str) -> str | None:
    if module in KNOWN:
        return _norm(KNOWN[module])
    dists = _installed().get(module)
    return _norm(dists[0]) if dists else None


def test_every_third_party_import_is_declared():
    core, everything = _declared()
    local = _local_modules() | {"uwlab"}
    problems = []
    for tree, allowed in (
        ("uwlab", core | {"mitsuba"}),
        ("tests", everything),
        ("bench", everything),
    ):
        for rel, line, mod, _ in _imports(tree):
            if mod in sys.stdlib_module_names or mod in local or mod == "__future__":
                continue
            dist = _distribution(mod)
            if dist is None:
                problems.append(f"{rel}:{line}: {mod}: no installed distribution provides it")
            elif dist not in allowed:
                problems.append(f"{rel}:{line}: {mod} (distribution {dist}) is not declared")
    assert not problems, "undeclared imports:\n  " + "\n  ".join(problems)


def test_mitsuba_is_in_the_reference_extra():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert any(
        _norm(r).startswith("mitsuba") for r in project["optional-dependencies"]["reference"]
    )


def test_optional_modules_are_imported_inside_functions_only():
    problems = [
        f"{rel}:{line}: {mod} imported at module level (import it where it is used)"
        for tree in ("uwlab", "bench")
        for rel, line, mod, at_top in _imports(tree)
        if mod in OPTIONAL and at_top
    ]
    assert not problems, "\n".join(problems)
