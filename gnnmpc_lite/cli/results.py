"""Pages whose figures come from stored result files: one renderer for every marked block of the docs.

A page marks a generated block with the result file(s) it comes from and the table kind that formats them::

    <!-- result: docs/results/rti_m1000_20261225.json table=rti_levers -->
    (generated: everything up to the closing marker is replaced)
    <!-- /result -->

and a single figure inline with a key path and a format spec::

    <!-- figure: docs/results/rti_m1000_20261225.json configs.spread.cpu_ms .1f -->6.7<!-- /figure -->

Paths are relative to the checkout (or else to the page's folder); several files may be named (``result: a.json b.json table=...``); other
``name=value`` words are the formatter's options (quote a value with spaces: ``group="1. paper scenarios"``). A key
path is dotted (``configs.spread.cpu_ms``, ``errors.0.mean_frac``; a key holding a dot, ``1. paper scenarios``, is
matched whole); ``scale=100`` multiplies the figure before formatting. The table kinds are the formatters of
:mod:`gnnmpc_lite.cli.result_tables` (a new kind: one function there). A JSON file may name a CSV of rows
(``"rows_csv": "data/x.csv"``), read into its ``rows``.

``gnnmpc-lite docs --results`` rewrites every page's blocks from their files (atomically, only pages that change);
``gnnmpc-lite docs --results --check`` lists the blocks whose text differs from what their files give (exit code 1),
and ``tests/test_results_pages.py`` fails on them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

from ..io import write_atomic
from .result_tables import FORMATTERS

__all__ = ["BLOCK", "FIGURE", "Result", "ResultKeyError", "load_result", "lookup", "render_text", "render_page",
           "marked_pages", "check_pages", "write_pages"]

ROOT = Path(__file__).resolve().parents[2]

#: A generated block: the opening marker on its own line, the generated text, the closing marker.
BLOCK = re.compile(r"^(?P<open><!-- result: (?P<args>[^\n]*?) -->)\n(?P<body>.*?)^<!-- /result -->", re.S | re.M)
#: An inline figure: its marker, the figure, the closing marker (one line; a marker quoted in backticks is text).
FIGURE = re.compile(r"(?<!`)(?P<open><!-- figure: (?P<args>[^\n]*?) -->)(?P<body>[^\n]*?)<!-- /figure -->")


class ResultKeyError(KeyError):
    """A key path a formatter or a figure asked for that the result file does not hold."""

    def __init__(self, path: str):
        super().__init__(path)
        self.path = path


class Node(dict):
    """A JSON object that knows its key path: a missing key raises :class:`ResultKeyError` naming the whole path."""

    def __init__(self, items, where: str):
        super().__init__(items)
        self.where = where

    def __missing__(self, key):
        raise ResultKeyError(f"{self.where}{key}")


class NodeList(list):
    """A JSON array that knows its key path (an index past its end raises :class:`ResultKeyError`)."""

    def __init__(self, items, where: str):
        super().__init__(items)
        self.where = where

    def __getitem__(self, i):
        try:
            return super().__getitem__(i)
        except IndexError:
            raise ResultKeyError(f"{self.where}{i}") from None


def _wrap(value, where: str = ""):
    if isinstance(value, dict):
        return Node({k: _wrap(v, f"{where}{k}.") for k, v in value.items()}, where)
    if isinstance(value, list):
        return NodeList([_wrap(v, f"{where}{i}.") for i, v in enumerate(value)], where)
    return value


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


@dataclass(frozen=True)
class Result:
    """One stored result file: ``path`` relative to the checkout and its ``data`` (missing keys name their path)."""

    path: str
    data: dict

    @property
    def provenance(self) -> dict:
        """The file's ``"provenance"`` object (:mod:`gnnmpc_lite.cli.provenance`)."""
        return self.data["provenance"]


def load_result(path: str, root: Path | None = None, here: Path | None = None) -> Result:
    """Read the result file ``path``: JSON, with its ``rows_csv`` read into ``rows``.

    Parameters
    ----------
    path : str
        Relative to ``root`` (default the checkout), or else to ``here`` (the page's folder).
    root, here : Path, optional
        The checkout and the folder of the page that names the file.
    """
    root = ROOT if root is None else Path(root)
    full = root / path
    if not full.is_file() and here is not None and (Path(here) / path).is_file():
        full = Path(here) / path
        path = full.resolve().relative_to(root.resolve()).as_posix()
    if not full.is_file():
        raise FileNotFoundError(f"result file {path} not found (looked for {full})")
    data = json.loads(full.read_text(encoding="utf-8"))
    if isinstance(data, dict) and "rows_csv" in data:
        table = root / data["rows_csv"]
        if not table.is_file():
            raise FileNotFoundError(f"{path} names rows_csv {data['rows_csv']}, not found (looked for {table})")
        data["rows"] = [{k: _number(v) for k, v in row.items()}
                        for row in csv.DictReader(io.StringIO(table.read_text(encoding="utf-8")))]
    return Result(path, _wrap(data))


def lookup(data, key: str):
    """The value at the dotted ``key`` of ``data`` (list indices are numbers; a key holding a dot matches whole)."""
    parts, node, where = key.split("."), data, ""
    while parts:
        if isinstance(node, list):
            if not parts[0].lstrip("-").isdigit():
                raise ResultKeyError(where + parts[0])
            node, where, parts = node[int(parts[0])], f"{where}{parts[0]}.", parts[1:]
            continue
        if not isinstance(node, dict):
            raise ResultKeyError(where + ".".join(parts))
        for n in range(len(parts), 0, -1):  # the longest run of parts that is one key
            name = ".".join(parts[:n])
            if name in node:
                node, where, parts = node[name], f"{where}{name}.", parts[n:]
                break
        else:
            raise ResultKeyError(where + parts[0])
    return node


def _split(args: str) -> tuple[list[str], dict]:
    words = shlex.split(args)
    files = [w for w in words if "=" not in w]
    options = dict(w.split("=", 1) for w in words if "=" in w)
    return files, options


def _render_block(args: str, root: Path, here: Path) -> str:
    files, options = _split(args)
    kind = options.pop("table", None)
    if kind is None:
        raise ValueError("no table=KIND (one of " + ", ".join(sorted(FORMATTERS)) + ")")
    if kind not in FORMATTERS:
        raise ValueError(f"unknown table kind {kind!r}; expected one of " + ", ".join(sorted(FORMATTERS)))
    if not files:
        raise ValueError("no result file named")
    results = [load_result(f, root, here) for f in files]
    try:
        text = FORMATTERS[kind](*results, **options)
    except ResultKeyError as exc:
        raise ValueError(f"result file {' '.join(files)} has no key {exc.path!r} (table {kind})") from None
    return text.rstrip("\n") + "\n"


def _render_figure(args: str, root: Path, here: Path) -> str:
    words = shlex.split(args)
    options = dict(w.split("=", 1) for w in words if "=" in w)
    words = [w for w in words if "=" not in w]
    if len(words) not in (2, 3):
        raise ValueError(f"expected 'FILE KEY [FORMAT]', got {args!r}")
    result = load_result(words[0], root, here)
    try:
        value = lookup(result.data, words[1])
    except ResultKeyError as exc:
        raise ValueError(f"result file {words[0]} has no key {exc.path!r}") from None
    if "scale" in options:
        value = float(value) * float(options["scale"])
    fmt = words[2] if len(words) == 3 else ""
    if isinstance(value, float) and math.isnan(value):
        return "-"
    return format(value, fmt)


def render_text(text: str, page: str = "<text>", root: Path | None = None) -> str:
    """``text`` with every marked block and figure filled from its result file(s).

    Raises
    ------
    ValueError
        Naming ``page``, the marker and the file or key, for a missing file or key, an unknown table kind or a
        malformed marker.
    """
    root = ROOT if root is None else Path(root)
    here = (root / page).parent

    def fill(match, render, block):
        try:
            new = render(match["args"], root, here)
        except (ValueError, FileNotFoundError) as exc:
            line = text.count("\n", 0, match.start()) + 1
            raise ValueError(f"{page}:{line}: marker {match['open']!r}: {exc}") from None
        return f"{match['open']}\n{new}<!-- /result -->" if block else f"{match['open']}{new}<!-- /figure -->"

    text = BLOCK.sub(lambda m: fill(m, _render_block, True), text)
    return FIGURE.sub(lambda m: fill(m, _render_figure, False), text)


def render_page(path, root: Path | None = None) -> str:
    """The page at ``path`` with its marked blocks filled (the file is not written)."""
    path = Path(path)
    root = ROOT if root is None else Path(root)
    name = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
    return render_text(path.read_text(encoding="utf-8"), name, root)


def marked_pages(root: Path | None = None) -> list[Path]:
    """``README.md`` and every ``docs/**/*.md`` of the checkout that holds a result or figure marker."""
    root = ROOT if root is None else Path(root)
    pages = [root / "README.md", *sorted((root / "docs").rglob("*.md"))]
    return [p for p in pages if p.is_file() and ("<!-- result:" in (t := p.read_text(encoding="utf-8"))
                                                 or "<!-- figure:" in t)]


def _differences(old: str, new: str, page: str) -> list[str]:
    out = []
    for pattern in (BLOCK, FIGURE):
        olds, news = list(pattern.finditer(old)), list(pattern.finditer(new))
        for a, b in zip(olds, news):
            if a["body"] != b["body"]:
                line = old.count("\n", 0, a.start()) + 1
                first = next((x for x, y in zip(a["body"].splitlines(), b["body"].splitlines()) if x != y),
                             a["body"].strip()[:80])
                out.append(f"{page}:{line}: {a['open']} differs from its result (page has: {first.strip()[:100]!r})")
    return out


def check_pages(pages=None, root: Path | None = None) -> list[str]:
    """One line per marked block or figure whose text differs from what its result file gives (empty: all agree)."""
    root = ROOT if root is None else Path(root)
    found = []
    for p in marked_pages(root) if pages is None else [Path(x) for x in pages]:
        old = p.read_text(encoding="utf-8")
        name = str(p.relative_to(root)) if p.is_relative_to(root) else str(p)
        found += _differences(old, render_text(old, name, root), name)
    return found


def write_pages(pages=None, root: Path | None = None) -> list[Path]:
    """Rewrite the marked blocks of ``pages`` (default :func:`marked_pages`) atomically; the pages that changed."""
    root = ROOT if root is None else Path(root)
    changed = []
    for p in marked_pages(root) if pages is None else [Path(x) for x in pages]:
        old = p.read_text(encoding="utf-8")
        new = render_text(old, str(p.relative_to(root)) if p.is_relative_to(root) else str(p), root)
        if new != old:
            write_atomic(p, new)
            changed.append(p)
    return changed


def run(check: bool = False, root: Path | None = None) -> int:
    """``gnnmpc-lite docs --results [--check]``: rewrite every marked page, or with ``check`` list the blocks that
    differ from their result files; prints one line per page or block, returns the exit code (1: a block differs)."""
    root = ROOT if root is None else Path(root)
    pages = marked_pages(root)
    if check:
        found = check_pages(pages, root)
        for line in found:
            print(line)
        print(f"{len(found)} marked blocks or figures differ from their result files in {len(pages)} pages"
              + ("; write them with `gnnmpc-lite docs --results`" if found else ""))
        return 1 if found else 0
    changed = write_pages(pages, root)
    for p in changed:
        print(f"rewrote {p.relative_to(root)}")
    print(f"{len(changed)} of {len(pages)} marked pages rewritten from their result files")
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(run(check="--check" in sys.argv[1:]))
