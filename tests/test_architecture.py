"""The package's import graph points one way (issue 8, docs/explanation/architecture.md).

A short AST walk over ``uwlab/`` (every ``import`` and ``from ... import``, at module level
and inside functions) checks:

- layers point one way: cli -> capture | calibrate | restore | design | reference -> model
  -> scene -> optics | sensor -> io -> errors (scene may use optics and sensor, optics
  and sensor use neither scene nor each other's callers);
- no imports between the application packages capture, calibrate, restore, design and
  reference;
- no private (underscore) name imported from another module, and no private module
  imported from outside its package;
- no dynamic ``importlib.import_module`` outside the command registry and the lazy exports
  of a package's own ``__init__`` (a data path that cannot be followed);
- no module over :data:`MAX_LINES` lines, except the numba kernel modules listed in
  :data:`KERNEL_MODULES`.

Each test prints every violation it finds, one per line.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "uwlab"

#: layer of each top-level part of uwlab; an import may only go to a lower layer
#: (or stay inside its own package), apart from the peer edges in BOTTOM_EDGES
LAYERS: dict[str, int] = {
    "__main__": 6,
    "cli": 5,
    "capture": 4,
    "calibrate": 4,
    "restore": 4,
    "design": 4,
    "reference": 4,
    "model": 3,
    "scene": 2,
    "optics": 1,
    "sensor": 1,
    "io": 0,
    "errors": -1,
    "": -1,  # uwlab/__init__.py (__version__)
}

#: the application packages, which must not import each other
APPLICATIONS = frozenset({"capture", "calibrate", "restore", "design", "reference"})

#: modules of numba kernels, allowed past the line limit (flat, hand-unrolled loops)
KERNEL_MODULES = frozenset(
    {
        "uwlab/model/kernels.py",
        "uwlab/model/blur_kernels.py",
        "uwlab/restore/tv_kernels.py",
    }
)

#: modules allowed to import by a computed name (``importlib.import_module``)
DYNAMIC_IMPORTERS = frozenset(
    {
        "uwlab/cli/registry.py",  # the command registry, fails loudly
        "uwlab/capture/__init__.py",  # lazy exports of its own modules
        "uwlab/restore/batch.py",  # --operator-factory module:function, a user's plug-in
    }
)

MAX_LINES = 500


@dataclass(frozen=True)
class Edge:
    source: str  # importing file, relative to the repository root
    line: int
    target: str  # imported module, dotted
    names: tuple[str, ...]  # names taken with ``from target import ...``

    def where(self) -> str:
        return f"{self.source}:{self.line}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _part(module: str) -> str:
    """The top-level part of uwlab a dotted module belongs to (``uwlab.scene.camera``: scene)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _files() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _edges(path: Path) -> list[Edge]:
    rel = path.relative_to(ROOT).as_posix()
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: list[Edge] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "uwlab":
                    out.append(Edge(rel, node.lineno, alias.name, ()))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            if target.split(".")[0] != "uwlab":
                continue
            names = tuple(a.name for a in node.names)
            out.append(Edge(rel, node.lineno, target, names))
            # ``from uwlab.cli import calibrate`` imports the module uwlab.cli.calibrate
            for name in names:
                if _is_module(f"{target}.{name}"):
                    out.append(Edge(rel, node.lineno, f"{target}.{name}", ()))
    return out


def _is_module(dotted: str) -> bool:
    """A module of uwlab (``from uwlab.restore import _kernels`` imports a module)."""
    sub = PACKAGE.joinpath(*dotted.split(".")[1:])
    return sub.with_suffix(".py").is_file() or (sub / "__init__.py").is_file()


def _all_edges() -> list[Edge]:
    return [e for path in _files() for e in _edges(path)]


def _source_module(edge: Edge) -> str:
    return _module_name(ROOT / edge.source)


def _report(title: str, violations: list[str]) -> str:
    return f"{len(violations)} {title}:\n  " + "\n  ".join(violations)


def test_every_part_of_uwlab_has_a_layer():
    parts = {_part(_module_name(p)) for p in _files()}
    missing = sorted(parts - set(LAYERS))
    assert not missing, f"give these parts of uwlab a layer in LAYERS: {missing}"


def test_layers_point_one_way():
    violations = []
    for e in _all_edges():
        src, dst = _part(_source_module(e)), _part(e.target)
        if src == dst or dst not in LAYERS or src not in LAYERS:
            continue
        if src in APPLICATIONS and dst in APPLICATIONS:
            continue  # reported by test_no_imports_between_applications
        if LAYERS[dst] >= LAYERS[src]:
            violations.append(
                f"{e.where()}: {src} (layer {LAYERS[src]}) imports {e.target} "
                f"({dst}, layer {LAYERS[dst]}): layers must point down"
            )
    assert not violations, _report("imports against the layers", violations)


def test_no_imports_between_applications():
    violations = [
        f"{e.where()}: {_part(_source_module(e))} imports {e.target}"
        for e in _all_edges()
        if _part(_source_module(e)) in APPLICATIONS
        and _part(e.target) in APPLICATIONS
        and _part(_source_module(e)) != _part(e.target)
    ]
    assert not violations, _report(
        "imports between capture, calibrate, restore, design, reference", violations
    )


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_private_names_across_modules():
    violations = []
    for e in _all_edges():
        me = _source_module(e)
        if e.target != me:
            for name in e.names:
                if _private(name) and not _is_module(f"{e.target}.{name}"):
                    violations.append(f"{e.where()}: {me} imports private {name} from {e.target}")
        # a private module (restore/_kernels.py) is for its own package only
        parts = e.target.split(".")
        for i, part in enumerate(parts):
            if _private(part):
                owner = ".".join(parts[:i])
                if not (me == owner or me.startswith(owner + ".")):
                    violations.append(f"{e.where()}: {me} imports private module {e.target}")
                break
    assert not violations, _report("private names imported across modules", violations)


def test_no_dynamic_imports_outside_the_registry():
    violations = []
    for path in _files():
        rel = path.relative_to(ROOT).as_posix()
        if rel in DYNAMIC_IMPORTERS:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = (
                f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            )
            if name in ("import_module", "__import__"):
                violations.append(f"{rel}:{node.lineno}: dynamic import ({name})")
    assert not violations, _report("dynamic imports (use a plain import)", violations)


def test_modules_stay_small():
    violations = []
    for path in _files():
        rel = path.relative_to(ROOT).as_posix()
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES and rel not in KERNEL_MODULES:
            violations.append(f"{rel}: {n} lines (limit {MAX_LINES}; split it along its seams)")
    assert not violations, _report("modules over the line limit", violations)


def test_the_walk_sees_known_edges():
    """The walk itself works: it finds imports at module level and inside functions."""
    edges = {(e.source, e.target) for e in _all_edges()}
    assert ("uwlab/scene/scene_toml.py", "uwlab.optics.water_toml") in edges
    assert ("uwlab/cli/simulate.py", "uwlab.model") in edges  # inside run()
    assert ("uwlab/__main__.py", "uwlab.cli.main") in edges
