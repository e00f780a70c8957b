"""Every figure of a marked page agrees with its stored result file: each block and inline figure of README.md and
docs/ is rendered again from its file (no benchmark runs) and compared with the page's text."""

import re
from pathlib import Path

import pytest

from gnnmpc_lite.cli.results import BLOCK, FIGURE, check_pages, marked_pages, render_page

ROOT = Path(__file__).resolve().parents[1]

#: The pages whose tables are generated, and the least number of blocks and figures each holds.
CONVERTED = {"docs/results/realtime.md": (2, 10), "docs/results/avoidance.md": (1, 0),
             "docs/results/scalability.md": (2, 0), "docs/results/hardware.md": (2, 0),
             "docs/guide/choose_the_levers.md": (0, 10)}


def test_the_converted_pages_are_marked():
    pages = {p.relative_to(ROOT).as_posix() for p in marked_pages()}
    assert set(CONVERTED) <= pages
    for page, (blocks, figures) in CONVERTED.items():
        text = (ROOT / page).read_text()
        assert len(BLOCK.findall(text)) >= blocks and len(FIGURE.findall(text)) >= figures, page


@pytest.mark.parametrize("page", sorted(p.relative_to(ROOT).as_posix() for p in marked_pages()))
def test_page_agrees_with_its_results(page):
    found = check_pages([ROOT / page])
    assert not found, "\n".join(found) + "\n(regenerate with `gnnmpc-lite docs --results`)"
    assert render_page(ROOT / page) == (ROOT / page).read_text()


def test_a_tampered_figure_is_found(tmp_path):
    text = (ROOT / "docs/results/hardware.md").read_text()
    assert "| GNN | 1.92 +- 0.40 |" in text
    page = tmp_path / "hardware.md"
    page.write_text(text.replace("| GNN | 1.92 +- 0.40 |", "| GNN | 1.82 +- 0.40 |"))
    found = check_pages([page])
    assert len(found) == 1 and "data/hardware_table.json" in found[0]


def test_a_tampered_inline_figure_is_found(tmp_path):
    text = (ROOT / "docs/guide/choose_the_levers.md").read_text()
    figure = FIGURE.search(text)
    page = tmp_path / "levers.md"
    page.write_text(text[:figure.start("body")] + "0.001" + text[figure.end("body"):])
    found = check_pages([page])
    assert len(found) == 1 and re.search(r"figure: .*rti_m1000_20261225\.json", found[0])
