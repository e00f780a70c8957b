"""The result renderer on synthetic files: a result JSON written here, the Markdown expected written out by hand."""

import json

import pytest

from gnnmpc_lite.cli import result_tables
from gnnmpc_lite.cli.provenance import provenance, provenance_line
from gnnmpc_lite.cli.results import check_pages, lookup, render_text, write_pages

PROV = {"machine": "test box", "dgemm_gflops": [50.0, 40.0], "dgemm_note": "thread CPU", "commit": "abc1234",
        "date": "2026-01-02", "command": "python -m benchmarks.x"}


@pytest.fixture
def checkout(tmp_path, monkeypatch):
    """A checkout with one result file and a formatter ``pairs`` registered for the test."""
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "r.json").write_text(json.dumps(
        {"provenance": PROV, "rows": [{"name": "a", "value": 1.234}, {"name": "b", "value": 5.0}],
         "groups": {"1. first": {"x": 0.5}}}))

    def pairs(result, unit="ms"):
        return provenance_line(result.provenance, result.path) + "\n\n| name | value |\n| --- | --- |\n" + "\n".join(
            f"| {r['name']} | {r['value']:.2f} {unit} |" for r in result.data["rows"])

    monkeypatch.setitem(result_tables.FORMATTERS, "pairs", pairs)
    return tmp_path


EXPECTED = ("<!-- result: docs/results/r.json table=pairs unit=s -->\n"
            "*Machine: test box · dgemm: 50.0 / 40.0 GFLOP/s before / after (thread CPU) · commit: `abc1234` "
            "(2026-01-02); stored in `docs/results/r.json`.*\n\n"
            "| name | value |\n| --- | --- |\n| a | 1.23 s |\n| b | 5.00 s |\n<!-- /result -->")


def test_block_is_filled_from_its_file_through_its_formatter(checkout):
    page = "Intro.\n\n<!-- result: docs/results/r.json table=pairs unit=s -->\nold text\n<!-- /result -->\n\nEnd.\n"
    assert render_text(page, "docs/p.md", checkout) == f"Intro.\n\n{EXPECTED}\n\nEnd.\n"


def test_inline_figure_with_format_scale_and_a_key_holding_a_dot(checkout):
    page = ("x <!-- figure: docs/results/r.json rows.0.value .1f -->9<!-- /figure --> ms, "
            "<!-- figure: r.json groups.1. first.x .0f scale=100 -->?<!-- /figure --> %")
    with pytest.raises(ValueError):  # the unquoted key with a space is two words: refused, not misread
        render_text(page, "docs/results/p.md", checkout)
    page = page.replace("groups.1. first.x", '"groups.1. first.x"')
    out = render_text(page, "docs/results/p.md", checkout)  # r.json relative to the page's folder
    assert out == page.replace(">9<", ">1.2<").replace(">?<", ">50<")
    assert lookup({"a": [{"b.c": 3}]}, "a.0.b.c") == 3


def test_check_finds_a_tampered_figure_and_write_repairs_it(checkout):
    page = checkout / "docs" / "p.md"
    page.write_text(f"Intro.\n\n{EXPECTED}\n")
    assert check_pages(root=checkout) == []
    page.write_text(page.read_text().replace("| a | 1.23 s |", "| a | 1.24 s |"))
    found = check_pages(root=checkout)
    assert len(found) == 1 and "docs/p.md:3" in found[0] and "1.24" not in EXPECTED
    assert write_pages(root=checkout) == [page] and check_pages(root=checkout) == []
    assert page.read_text() == f"Intro.\n\n{EXPECTED}\n"
    assert write_pages(root=checkout) == []  # nothing to change: nothing written


@pytest.mark.parametrize("marker, words", [
    ("<!-- result: docs/results/missing.json table=pairs -->", ("docs/p.md:1", "missing.json", "not found")),
    ("<!-- result: docs/results/r.json table=nope -->", ("docs/p.md:1", "unknown table kind 'nope'", "pairs")),
    ("<!-- result: docs/results/r.json -->", ("docs/p.md:1", "no table=KIND",)),
])
def test_bad_block_names_page_marker_and_what_is_missing(checkout, marker, words):
    with pytest.raises(ValueError) as err:
        render_text(f"{marker}\n<!-- /result -->\n", "docs/p.md", checkout)
    assert all(w in str(err.value) for w in words) and marker in str(err.value)


def test_missing_key_is_named_with_its_whole_path(checkout):
    with pytest.raises(ValueError, match=r"docs/p.md:2: marker .*has no key 'rows.5'"):
        render_text("x\n<!-- figure: docs/results/r.json rows.5.value .1f -->1<!-- /figure -->", "docs/p.md",
                    checkout)
    (checkout / "docs" / "results" / "bare.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(ValueError, match=r"bare.json has no key 'provenance' \(table pairs\)"):
        render_text("<!-- result: docs/results/bare.json table=pairs -->\n<!-- /result -->", "docs/p.md", checkout)


def test_provenance_of_a_run_now():
    p = provenance(dgemm_gflops=(1, 2.5), command="python -m benchmarks.rti --quick", machine="m")
    assert p["machine"] == "m" and p["dgemm_gflops"] == [1.0, 2.5] and p["command"].endswith("--quick")
    assert p["commit"] and len(p["date"]) == 10 and "dgemm_note" not in p
    assert "dgemm: 1.0 / 2.5 GFLOP/s before / after" in provenance_line(p, "x.json")
    assert "dgemm: not needed" in provenance_line(dict(p, dgemm_gflops=None, dgemm_note="not needed"), "x.json")
    assert "unknown, stored at `c0ffee1`" in provenance_line(dict(p, commit="unknown", stored_at="c0ffee1"), "x")


def test_docs_results_check_exit_code_and_quoted_markers_are_text(checkout, capsys):
    from gnnmpc_lite.cli.results import run

    page = checkout / "docs" / "p.md"
    page.write_text(f"Syntax: `<!-- figure: FILE KEY FORMAT -->x<!-- /figure -->`.\n\n{EXPECTED}\n")
    assert run(check=True, root=checkout) == 0
    page.write_text(page.read_text().replace("| b | 5.00 s |", "| b | 5 s |"))
    assert run(check=True, root=checkout) == 1 and "docs/p.md:3" in capsys.readouterr().out
    assert run(root=checkout) == 0 and run(check=True, root=checkout) == 0
