"""The one base class of every error the user can cause.

``DataPoseError`` is bad input (a file, an option, a mapping); its message is
one line meant for the user, naming the file, keyframe, joint or option and
the problem. The CLI turns exactly these into exit status 2; any other
exception is a bug and keeps its traceback. It is a ``ValueError`` so that
callers catching ``ValueError`` keep working.
"""

from __future__ import annotations


class DataPoseError(ValueError):
    """Bad input; the message (one line) says what is wrong and where."""
