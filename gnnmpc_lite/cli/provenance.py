"""Where a stored result came from: the machine, its dgemm rate, the commit, the date and the command.

Every result file a page is rendered from (:mod:`gnnmpc_lite.cli.results`) holds one ``"provenance"`` object::

    {"machine": "2-core VM, nothing else running", "dgemm_gflops": 52.3 | [52.3, 49.4] | null,
     "dgemm_note": "single thread, thread CPU", "commit": "bba52ac", "date": "2026-12-25",
     "command": "python -m benchmarks.rti ...", "note": "what else a reader should know (optional)"}

``dgemm_gflops`` is :func:`gnnmpc_lite.timing.dgemm_gflops` (one rate, or the rates before and after the run), or
``null`` where the figures do not depend on the machine's speed (``dgemm_note`` then says why). ``commit`` is the
commit whose code ran, ``"unknown"`` where it is not known (``stored_at`` then names the commit that stored the
file). A benchmark adds the object with :func:`provenance` when it writes ``--json``; :func:`provenance_line` is the
line each rendered table opens with.
"""

from __future__ import annotations

import datetime
import os
import shlex
import subprocess
import sys
from pathlib import Path

__all__ = ["MACHINE_ENV", "commit", "provenance", "provenance_line", "format_commit", "format_dgemm"]

ROOT = Path(__file__).resolve().parents[2]  # the checkout: gnnmpc_lite/cli/provenance.py -> ../../

#: Environment variable naming the machine in a result file (default: a description from ``os`` and the CPU count).
MACHINE_ENV = "GNNMPC_MACHINE"


def commit(root: Path | None = None) -> str:
    """The checkout's short commit hash (``+changes`` when ``gnnmpc_lite/`` or ``benchmarks/`` differ from it), or
    ``"unknown"`` outside a git checkout."""
    root = ROOT if root is None else Path(root)
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "gnnmpc_lite", "benchmarks"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return (head + ("+changes" if dirty else "")) if head else "unknown"


def _machine() -> str:
    named = os.environ.get(MACHINE_ENV, "").strip()
    if named:
        return named
    u = os.uname()
    return f"{u.sysname} {u.machine}, {os.cpu_count()} cores"


def provenance(*, dgemm_gflops=None, dgemm_note: str | None = None, command: str | None = None,
               machine: str | None = None, argv=None) -> dict:
    """The ``"provenance"`` object of a result file written now.

    Parameters
    ----------
    dgemm_gflops : float, sequence of float or None
        The single-thread dgemm rate(s) of the run (:func:`gnnmpc_lite.timing.dgemm_gflops`), e.g. before and after
        it; ``None`` where the figures do not depend on the machine's speed.
    dgemm_note : str, optional
        What the rate means or why there is none (e.g. ``"not needed: errors only"``).
    command : str, optional
        The command that made the file (default: ``python -m`` the running module with ``argv``).
    machine : str, optional
        The machine (default: ``$GNNMPC_MACHINE``, else the OS, architecture and CPU count).
    argv : sequence of str, optional
        The arguments of the command (default ``sys.argv[1:]``).

    Returns
    -------
    dict
        ``machine``, ``dgemm_gflops``, ``dgemm_note`` (if given), ``commit``, ``date`` (ISO, UTC) and ``command``.
    """
    if command is None:
        argv = sys.argv[1:] if argv is None else list(argv)
        main = sys.modules.get("__main__")
        spec = getattr(main, "__spec__", None)
        head = f"python -m {spec.name}" if spec is not None and spec.name else Path(sys.argv[0]).name
        command = " ".join([head, *map(shlex.quote, argv)])
    if dgemm_gflops is not None:
        dgemm_gflops = ([float(v) for v in dgemm_gflops] if isinstance(dgemm_gflops, (list, tuple))
                        else float(dgemm_gflops))
    out = {"machine": machine or _machine(), "dgemm_gflops": dgemm_gflops}
    if dgemm_note:
        out["dgemm_note"] = dgemm_note
    out.update(commit=commit(), date=datetime.datetime.now(datetime.timezone.utc).date().isoformat(),
               command=command)
    return out


def format_dgemm(p: dict) -> str:
    """The dgemm rate of a provenance object as a page states it, e.g. ``52.3 / 49.4 GFLOP/s before / after``."""
    rate, note = p.get("dgemm_gflops"), p.get("dgemm_note")
    if rate is None:
        return note or "not recorded"
    text = (" / ".join(f"{v:.1f}" for v in rate) + " GFLOP/s" + (" before / after" if len(rate) == 2 else "")
            if isinstance(rate, list) else f"{rate:.1f} GFLOP/s")
    return f"{text} ({note})" if note else text


def provenance_line(p: dict, stored_in: str, extra: str = "") -> str:
    """The italic line a rendered table opens with: machine, dgemm rate, commit and the file it is stored in.

    Parameters
    ----------
    p : dict
        A result file's ``"provenance"`` object (keys ``machine``, ``dgemm_gflops``, ``commit``; ``date`` shown
        when present).
    stored_in : str
        The result file's path relative to the checkout.
    extra : str, optional
        Appended after the file's name (e.g. ``", figure docs/figures/rti.png"``).
    """
    date = f" ({p['date']})" if p.get("date") else ""
    return (f"*Machine: {p['machine']} · dgemm: {format_dgemm(p)} · commit: {format_commit(p)}{date}; "
            f"stored in `{stored_in}`{extra}.*")


def format_commit(p: dict) -> str:
    """The commit whose code made the result, e.g. ```bba52ac```, or ``stored at `cca8c7d``` where only the commit
    that stored the file is known (``"commit": "unknown"``, ``"stored_at": ...``)."""
    if p["commit"] == "unknown" and p.get("stored_at"):
        return f"unknown, stored at `{p['stored_at']}`"
    return f"`{p['commit']}`"
