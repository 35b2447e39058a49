"""Quoting override values for Hydra: values with spaces, commas, brackets or non-ASCII letters (issue 28).

:func:`quoted` makes a value an override can carry as it is (``f"store={quoted(path)}"``: what
``python -m fpirhc.paper`` passes); :func:`quote_hint` tells a user whose value Hydra could not parse how to
quote it.
"""
from __future__ import annotations

__all__ = ["quoted", "quote_hint"]


def quote_hint(arg: str) -> str:
    """A hint for an override Hydra cannot parse because its value holds characters its grammar does not take
    unquoted (spaces, commas, non-ASCII letters, ...): how to quote it ('' if that is not the reason)."""
    key, eq, value = arg.partition("=")
    if not eq or value[:1] in ("'", '"') or (value.isascii() and not any(ch in value for ch in " ,()[]{}'\"")):
        return ""
    return f" (quote a value with spaces, commas or non-ASCII characters: {key}='{value}', in the shell \"{key}='{value}'\")"


def quoted(value) -> str:
    """``value`` as a Hydra quoted string (for an override built by code: ``f"store={quoted(path)}"``), so that
    spaces, commas, brackets and non-ASCII letters reach the config as they are."""
    v = str(value).replace("${", "\\${")
    tail = len(v) - len(v.rstrip("\\"))
    v = v + "\\" * tail  # backslashes are literal in Hydra's quoted strings, except before the closing quote
    if "'" not in v:
        return f"'{v}'"
    if '"' not in v:
        return f'"{v}"'
    return "'" + v.replace("'", "\\'") + "'"
