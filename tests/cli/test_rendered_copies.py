"""The rendered notebooks in docs/notebooks/ hold their notebook's code cells (source text compared, nothing
executed): a copy that falls behind its notebook fails here, and ``gnnmpc-lite docs --stale`` renders it again."""

import json
from pathlib import Path

from gnnmpc_lite.cli import main
from gnnmpc_lite.cli.notebooks import NOTEBOOKS, notebook_code, rendered_code, stale_notebooks

ROOT = Path(__file__).resolve().parents[2]


def _notebook(path, cells):
    path.write_text(json.dumps({"cells": [{"cell_type": kind, "source": src, "metadata": {}} for kind, src in cells],
                                "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    return path


def _rendering(blocks_and_outputs):
    """Markdown as nbconvert's MarkdownExporter writes it: fenced code, outputs indented by four spaces."""
    parts = []
    for code, output in blocks_and_outputs:
        parts.append(f"\n```python\n{code}\n```\n")
        if output:
            parts.append("\n" + "".join(f"    {line}\n" for line in output.splitlines()))
    return "# title\n" + "".join(parts)


def test_every_rendered_copy_holds_its_notebooks_code_cells():
    assert sorted(NOTEBOOKS.glob("*.ipynb")), "no notebooks found"
    assert stale_notebooks() == {}, "render the stale copies with `gnnmpc-lite docs --stale`"


def test_a_changed_missing_or_extra_cell_makes_a_copy_stale_and_outputs_never_count(tmp_path):
    nb = _notebook(tmp_path / "01_x.ipynb", [("markdown", "Intro\n```python\nexample()\n```\n"),
                                              ("code", ["import numpy as np\n", "print(np.pi)"]),
                                              ("code", "x = 1")])
    assert notebook_code(nb) == ["example()", "import numpy as np\nprint(np.pi)", "x = 1"]
    out = tmp_path / "docs"
    out.mkdir()
    md = out / "01_x.md"
    good = [("example()", ""), ("import numpy as np\nprint(np.pi)", "```python\n3.14159"), ("x = 1", "")]
    md.write_text(_rendering(good))
    assert rendered_code(md.read_text()) == notebook_code(nb)  # the indented output's fence does not count
    assert stale_notebooks([nb], out) == {}
    md.write_text(_rendering([good[0], ("import numpy as np\nprint(np.e)", ""), good[2]]))
    assert stale_notebooks([nb], out) == {"01_x": "code block 2 differs"}
    md.write_text(_rendering(good[:2]))
    assert stale_notebooks([nb], out) == {"01_x": "3 code blocks in the notebook, 2 in 01_x.md"}
    md.unlink()
    assert "no rendered copy" in stale_notebooks([nb], out)["01_x"]


def test_docs_check_lists_the_stale_copies_and_executes_nothing(tmp_path, capsys):
    nb = _notebook(tmp_path / "02_y.ipynb", [("code", "raise SystemExit('executed!')")])
    out = tmp_path / "docs"
    out.mkdir()
    assert main(["docs", str(nb), "--out", str(out), "--check"]) == 1
    assert "02_y: stale (no rendered copy" in capsys.readouterr().out
    (out / "02_y.md").write_text(_rendering([("raise SystemExit('executed!')", "")]))
    assert main(["docs", str(nb), "--out", str(out), "--check"]) == 0
    assert main(["docs", str(nb), "--out", str(out), "--stale"]) == 0  # up to date: nothing is run
    assert "every rendered copy is up to date" in capsys.readouterr().out
