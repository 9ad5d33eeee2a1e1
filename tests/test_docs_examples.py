"""Run every Python block of docs/examples.md, so the documented API works as printed.

Each block asserts its own physics (against the closed form, the linear response, the truth
of a synthetic log, the untuned car), so a block that runs but gives wrong numbers fails.
"""

import pathlib
import re

import pytest

# each block compiles its own programs and shares little with the others: let the two xdist
# workers of a whole-suite run take them one by one (tests/conftest.py)
SPLIT_ACROSS_WORKERS = True
DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "examples.md"
BLOCKS = re.findall(r"^## (.+?)\n.*?^```python\n(.*?)^```", DOC.read_text(), re.M | re.S)


def test_examples_found():
    assert len(BLOCKS) >= 5, "docs/examples.md lost its examples"


@pytest.mark.slow
@pytest.mark.parametrize("title,code", BLOCKS, ids=[t for t, _ in BLOCKS])
def test_example_runs(title, code, capsys):
    exec(compile(code, f"docs/examples.md: {title}", "exec"), {"__name__": "__example__"})
    assert capsys.readouterr().out.strip(), "each example prints its result"
