"""Render the notebooks with their figures into ``docs/notebooks/`` (markdown + PNGs), for readers of the repository.

Usage: ``gnnmpc-lite docs [NOTEBOOK ...] [--fast] [--out docs/notebooks]`` (or ``python -m
benchmarks.render_notebooks``, a thin script over this module). Each notebook is executed top to bottom in
``notebooks/`` with matplotlib's inline backend (so every figure is captured, unlike the ``Agg`` backend the tests use) and written as ``NAME.md`` with its
figures in ``NAME_files/``. The notebooks in git stay output-free; only the rendered copies carry outputs.
``docs/notebooks/README.md`` lists each rendered notebook with its run time, the mode (full or ``GNNMPC_FAST=1``),
the load average, this machine's dgemm rate and the commit (one row per notebook and mode; rows of notebooks not
run again are kept). ``--time-only`` executes and records the time without rewriting the markdown (for the fast
runs' times beside the full renderings).

A rendered copy is *stale* when its code cells differ from its notebook's (:func:`stale_notebooks`, a comparison of
source text, nothing executed): ``gnnmpc-lite docs --check`` lists the stale copies (exit code 1 if any), and
``gnnmpc-lite docs --stale`` renders exactly those, so one command brings every copy up to date.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the checkout: gnnmpc_lite/cli/notebooks.py -> ../../
NOTEBOOKS = ROOT / "notebooks"
INLINE = "module://matplotlib_inline.backend_inline"
INDEX = "README.md"
HEADER = ("| notebook | mode | run time (s) | load average (1 min) | dgemm (GFLOP/s) | commit |\n"
          "| --- | --- | ---: | ---: | ---: | --- |\n")


#: A fenced Python block as the markdown exporter writes a code cell (and as a markdown cell may hold one).
FENCE = re.compile(r"^```python\n(.*?)\n```$", re.S | re.M)


def rendered_code(text: str) -> list[str]:
    """The fenced Python blocks of a rendered copy's markdown, in order (outputs are indented, never fenced)."""
    return FENCE.findall(text)


def notebook_code(path) -> list[str]:
    """The blocks a rendering of the notebook at ``path`` must hold, in order: each code cell's source, and the
    fenced Python blocks inside its markdown cells (read as JSON: nothing is executed or imported)."""
    cells = json.loads(Path(path).read_text(encoding="utf-8")).get("cells", [])
    out = []
    for cell in cells:
        source = cell.get("source", "")
        source = "".join(source) if isinstance(source, list) else source
        if cell.get("cell_type") == "code":
            out.append(source)
        elif cell.get("cell_type") == "markdown":
            out.extend(FENCE.findall(source))
    return out


def stale_notebooks(paths=None, out: Path | None = None) -> dict[str, str]:
    """``{notebook name: why}`` of every notebook in ``paths`` (default every ``notebooks/*.ipynb``) whose rendered
    copy ``out/NAME.md`` (default ``docs/notebooks/``) is missing or has other code cells than the notebook."""
    out = ROOT / "docs" / "notebooks" if out is None else Path(out)
    stale = {}
    for p in paths or sorted(NOTEBOOKS.glob("*.ipynb")):
        p = Path(p)
        md = out / f"{p.stem}.md"
        if not md.is_file():
            stale[p.stem] = f"no rendered copy {md}"
            continue
        want, got = notebook_code(p), rendered_code(md.read_text(encoding="utf-8"))
        if want != got:
            i = next((k for k, (a, b) in enumerate(zip(want, got)) if a != b), min(len(want), len(got)))
            stale[p.stem] = (f"code block {i + 1} differs" if i < min(len(want), len(got)) else
                             f"{len(want)} code blocks in the notebook, {len(got)} in {md.name}")
    return stale


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "gnnmpc_lite", "notebooks"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def execute(path: Path, *, fast: bool, timeout: int = 900):
    """Execute one notebook in its folder; returns ``(notebook node, wall seconds)``.

    The kernel inherits this process's environment with ``GNNMPC_FAST`` set to ``"1"`` (``fast``) or ``"0"``,
    ``MPLBACKEND`` set to the inline backend and ``MUJOCO_GL=egl``.
    """
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    env = {"GNNMPC_FAST": "1" if fast else "0", "MPLBACKEND": INLINE, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel is started from this environment
    try:
        client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}})
        t0 = time.perf_counter()
        client.execute()
        seconds = time.perf_counter() - t0
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb, seconds


def slow_cells(nb, at_least: float = 10.0) -> list[tuple[int, float]]:
    """``(cell index, seconds)`` of the executed cells that took ``at_least`` seconds (nbclient's timestamps)."""
    from datetime import datetime

    out = []
    for i, cell in enumerate(nb.cells):
        t = cell.get("metadata", {}).get("execution", {})
        start, end = t.get("iopub.execute_input"), t.get("shell.execute_reply")
        if start and end:
            secs = (datetime.fromisoformat(end.replace("Z", "+00:00"))
                    - datetime.fromisoformat(start.replace("Z", "+00:00"))).total_seconds()
            if secs >= at_least:
                out.append((i, secs))
    return out


def to_markdown(nb, name: str, out: Path) -> list[Path]:
    """Write ``out/NAME.md`` and its figures ``out/NAME_files/*.png``; returns the files written."""
    from nbconvert import MarkdownExporter

    from gnnmpc_lite.io import write_atomic

    files_dir = f"{name}_files"
    body, resources = MarkdownExporter().from_notebook_node(
        nb, resources={"output_files_dir": files_dir, "unique_key": name})
    figures = out / files_dir
    if figures.is_dir():  # figures of an earlier rendering that this one no longer makes
        for old in figures.iterdir():
            old.unlink()
    written = []
    for rel, data in sorted(resources.get("outputs", {}).items()):
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(target, data)
        written.append(target)
    md = out / f"{name}.md"
    write_atomic(md, body)
    return [md, *written]


def update_index(out: Path, rows: dict[str, str]) -> None:
    from gnnmpc_lite.io import write_atomic

    index = out / INDEX
    old = {}
    if index.is_file():  # rows are keyed by (notebook, mode): a fast and a full time can stand side by side
        for line in index.read_text().splitlines():
            m = re.match(r"\| \[(\d\d_[^\]]+)\]\([^)]*\) \| (\w+) \|", line)
            if m:
                old[(m.group(1), m.group(2))] = line
    old.update(rows)
    text = ("# Notebooks, rendered with their figures\n\n"
            "Made by `gnnmpc-lite docs` (`python -m benchmarks.render_notebooks`), which executes each notebook in\n"
            "`notebooks/` and writes it here as markdown with its figures. Mode *full* is the notebook as a reader\n"
            "runs it (`GNNMPC_FAST` unset); *fast* is the short run of the tests (`GNNMPC_FAST=1`). Run times are\n"
            "wall times on a shared 2-core machine; the load average and the single-thread dgemm rate say how busy\n"
            "it was.\n\n"
            + HEADER + "".join(old[k] + "\n" for k in sorted(old))
            + "\nRender again with `gnnmpc-lite docs --stale` (the notebooks whose code cells differ from their\n"
              "rendered copy's; `gnnmpc-lite docs --check` lists them, and a test fails on them), `gnnmpc-lite docs`\n"
              "(every notebook, full runs; ~5 min each at most) or `gnnmpc-lite docs notebooks/07_baselines.ipynb`;\n"
              "`--fast --time-only` records the short run's time.\n")
    write_atomic(index, text)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The renderer's options (shared by ``python -m benchmarks.render_notebooks`` and ``gnnmpc-lite docs``)."""
    ap.add_argument("notebooks", nargs="*", type=Path, default=None,
                    help="notebooks to render (default: every notebooks/*.ipynb)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "notebooks", help="folder for NAME.md and NAME_files/")
    ap.add_argument("--fast", action="store_true", help="short runs (GNNMPC_FAST=1) instead of the full notebooks")
    ap.add_argument("--timeout", type=int, default=900, help="seconds allowed per cell")
    ap.add_argument("--time-only", action="store_true",
                    help="only execute and record the run time in the index, keep the rendered markdown")
    ap.add_argument("--stale", action="store_true",
                    help="render only the notebooks whose rendered copy's code cells differ from the notebook's (or "
                         "that have none), so one command brings every copy up to date")
    ap.add_argument("--check", action="store_true",
                    help="execute nothing: list the stale rendered copies and exit with code 1 if there is one")


def run(args) -> int:
    """Render ``args.notebooks`` (every notebook if empty) into ``args.out``; prints one line per notebook."""
    paths = args.notebooks or sorted(NOTEBOOKS.glob("*.ipynb"))
    for p in paths:  # every input checked before the first (long) execution
        if not Path(p).is_file() or Path(p).suffix != ".ipynb":
            raise FileNotFoundError(f"not a notebook file: {p}")
    if getattr(args, "check", False) or getattr(args, "stale", False):
        stale = stale_notebooks(paths, args.out)
        for name, why in stale.items():
            print(f"{name}: stale ({why})")
        if getattr(args, "check", False):
            print(f"{len(stale)} of {len(paths)} rendered copies stale" + (f"; render them with `gnnmpc-lite docs "
                  "--stale`" if stale else ""))
            return 1 if stale else 0
        paths = [p for p in paths if Path(p).stem in stale]
        if not paths:
            print("every rendered copy is up to date")
            return 0
    if not args.timeout >= 1:  # nbclient reads 0 or a negative timeout as "no limit"
        raise ValueError(f"`--timeout` must be a whole number of seconds >= 1 per cell, got {args.timeout}")
    try:
        import matplotlib_inline  # noqa: F401
        import nbclient  # noqa: F401
        import nbconvert  # noqa: F401
    except ImportError as exc:
        raise SystemExit(f"rendering needs the `notebooks` extra (pip install -e '.[notebooks]'): {exc}") from exc
    from gnnmpc_lite.timing import dgemm_gflops  # single-thread, like the control loop

    args.out.mkdir(parents=True, exist_ok=True)
    commit = _commit()
    rows = {}
    for p in paths:
        p = Path(p).resolve()
        gflops = dgemm_gflops()
        load0 = os.getloadavg()[0]
        print(f"{p.name}: running ({'fast' if args.fast else 'full'}) ...", file=sys.stderr, flush=True)
        nb, seconds = execute(p, fast=args.fast, timeout=args.timeout)
        load = 0.5 * (load0 + os.getloadavg()[0])
        for i, secs in slow_cells(nb):
            print(f"  cell {i}: {secs:.0f} s", file=sys.stderr)
        if args.time_only:
            print(f"{p.name}: {seconds:.0f} s, load {load:.1f}, dgemm {gflops:.1f} GFLOP/s (timed only)", flush=True)
        else:
            files = to_markdown(nb, p.stem, args.out)
            size = sum(f.stat().st_size for f in files)
            print(f"{p.name}: {seconds:.0f} s, load {load:.1f}, dgemm {gflops:.1f} GFLOP/s -> {files[0]} "
                  f"({len(files) - 1} figures, {size / 1e3:.0f} kB)", flush=True)
        mode = "fast" if args.fast else "full"
        rows[(p.stem, mode)] = (f"| [{p.stem}]({p.stem}.md) | {mode} | {seconds:.0f} | {load:.1f} | {gflops:.1f} "
                                f"| {commit} |")
    update_index(args.out, rows)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
