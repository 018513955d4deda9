"""The docstring examples of uwlab.optics run (so they cannot rot)."""

from __future__ import annotations

import doctest
import importlib
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from uwlab.optics.jerlov import JERLOV_TYPES, PartialBandWarning, jerlov_effective

MODULES = ["phase.base", "phase.analytic", "phase.table", "config", "spectral", "jerlov", "water"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"uwlab.optics.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0


DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_water_presets_reference_example_runs_and_prints_what_it_says(capsys):
    text = (DOCS / "reference" / "water-presets.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    exec(compile(code, "water-presets.md", "exec"), {})
    printed = capsys.readouterr().out.splitlines()
    # every print's output is written in the comment that follows it
    lines = code.splitlines()
    expected = []
    for i, ln in enumerate(lines):
        if ln.startswith("print("):
            comment = ln.split("# ", 1)[1] if "# " in ln else lines[i + 1].removeprefix("# ")
            expected.append(comment)
    assert printed == expected


def test_water_presets_reference_table_matches_the_code():
    text = (DOCS / "reference" / "water-presets.md").read_text()
    rows = [ln for ln in text.splitlines() if re.match(r"\| (I|IA|IB|II|III|\dC) \|", ln)]
    rows = [r for r in rows if r.count("|") == 12]
    assert len(rows) == len(JERLOV_TYPES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PartialBandWarning)
        for row in rows:
            cells = [c.strip() for c in row.strip("|").split("|")]
            e = jerlov_effective(cells[0])
            doc = np.array([float(x) for x in cells[1:10]])
            code = np.concatenate([e.absorption, e.scattering, e.extinction])
            np.testing.assert_allclose(doc, code, rtol=6e-4)
            assert cells[10].startswith("yes") == e.partial
