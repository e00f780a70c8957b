"""Progress of the library's long calls (:func:`~gnnmpc_lite.control.tracking.run_tracking`,
:func:`~gnnmpc_lite.train.fitting.fit`, :func:`~gnnmpc_lite.data.collect`) on stderr.

Each takes ``progress=None | True | False``: ``None`` (the default) shows it when stderr is a terminal and stays
silent otherwise (tests, CI, a redirected log), ``True`` always shows it, ``False`` never. On a terminal a bar is
redrawn in place; elsewhere (``True`` without a terminal) one line is written per tenth of the work.
"""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar", "progress_on"]


def progress_on(progress) -> bool:
    """Whether to show progress for ``progress`` (``None``: stderr is a terminal; ``True``/``False``: as given).

    Raises
    ------
    TypeError
        ``progress`` is neither None nor a bool.
    """
    if progress is None:
        isatty = getattr(sys.stderr, "isatty", None)
        return bool(isatty()) if callable(isatty) else False
    if isinstance(progress, bool):
        return progress
    raise TypeError(f"`progress` must be None (on a terminal only), True or False, got {type(progress).__name__}")


class ProgressBar:
    """``bar(done, total)`` writes ``[#####.....] done/total unit, elapsed, ETA`` to stderr.

    Parameters
    ----------
    unit : str
        What is counted (``"steps"``, ``"trajectories"``).
    stream : file, optional
        Default ``sys.stderr`` at each call.
    """

    width = 30

    def __init__(self, unit: str, stream=None):
        self.unit, self._stream, self._t0, self._shown = unit, stream, time.perf_counter(), -1

    def __call__(self, done: int, total: int, eta: float | None = None) -> None:
        stream = self._stream or sys.stderr
        tty = bool(getattr(stream, "isatty", lambda: False)())
        tenth = int(10 * done / max(total, 1))
        if not tty and done < total and tenth == self._shown:  # a log gets one line per tenth
            return
        self._shown = tenth
        elapsed = time.perf_counter() - self._t0
        if eta is None:
            eta = elapsed / done * (total - done) if done else float("nan")
        fill = int(self.width * done / max(total, 1))
        end = "\n" if done >= total or not tty else "\r"
        stream.write(f"[{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} {self.unit}, {elapsed:.0f} s, "
                     f"ETA {eta:.0f} s{end}")
        stream.flush()
