"""The table kinds of the result pages: one function per kind turns stored result files into Markdown.

Each formatter takes the :class:`~gnnmpc_lite.cli.results.Result` objects a block names and the block's options
(strings) and returns the block's text; it is registered under its name with :func:`table`. A missing key in a
result file raises :class:`~gnnmpc_lite.cli.results.ResultKeyError`, which the renderer reports with the page, the
marker and the key. Only the standard library and the core are used (the renderer runs with the core alone). One module per
family of pages: :mod:`.period`, :mod:`.tracking`, :mod:`.scaling`.
"""

from __future__ import annotations

from . import period, scaling, tracking  # noqa: F401  (each module registers its kinds)
from .period import RTI_LABELS, rti_markdown
from .registry import FORMATTERS, table
from .tracking import ablation_markdown

__all__ = ["FORMATTERS", "RTI_LABELS", "table", "rti_markdown", "ablation_markdown"]
