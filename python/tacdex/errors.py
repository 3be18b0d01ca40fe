"""Errors that describe a problem with what the user gave (a file, a directory, a flag)
rather than a bug. They subclass the built-in exception a caller would catch anyway
(ValueError, FileNotFoundError), and their message names the file or flag and the problem,
so the `tacdex` CLI prints them as one line instead of a traceback."""
from __future__ import annotations


class TacdexError(Exception):
    """Base of the user-facing errors: the message alone says what is wrong."""


class InputError(TacdexError, ValueError):
    """A file or value that cannot be used: unreadable, truncated, inconsistent, out of range."""


class MissingInputError(TacdexError, FileNotFoundError):
    """A file or directory that should be there is not."""


class RunStateError(TacdexError, ValueError):
    """An output directory whose run conflicts with the request (a run already there, or
    one trained with other settings)."""
