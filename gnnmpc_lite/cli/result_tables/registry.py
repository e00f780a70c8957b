"""The registry of the result pages' table kinds: :func:`table` registers a formatter under its kind's name."""

from __future__ import annotations

__all__ = ["FORMATTERS", "table"]

#: ``{kind: formatter}``: the table kinds a ``<!-- result: ... table=KIND -->`` block may name.
FORMATTERS: dict = {}


def table(name: str):
    """Register the decorated function as the formatter of table kind ``name``."""
    def register(fn):
        FORMATTERS[name] = fn
        return fn
    return register
