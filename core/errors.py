"""The one base class of every error the user can cause.

``DataPoseError`` is bad input (a file, an option, a mapping); its message is
one line meant for the user, naming the file, keyframe, joint or option and
the problem. The CLI turns exactly these into exit status 2; any other
exception is a bug and keeps its traceback. It is a ``ValueError`` so that
callers catching ``ValueError`` keep working. ``short`` and ``closest`` help
word those messages (a value cut short, the name a misspelt one meant).
"""

from __future__ import annotations

import difflib


class DataPoseError(ValueError):
    """Bad input; the message (one line) says what is wrong and where."""


def short(value, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (a message stays one short line)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def closest(word: str, choices) -> str | None:
    """The choice a misspelt ``word`` most likely meant (difflib, ratio >= 0.6), or None."""
    close = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return close[0] if close else None
