"""The one exception type of :mod:`pica_mi.capture`.

Every :class:`CaptureError` message is a single line of the form ``<where>: <problem>``, where
``<where>`` names the file (with a line number where it helps), or the camera / frame, so that
a failing run over thousands of files says which one to look at.
"""
from __future__ import annotations

import os


class CaptureError(ValueError):
    """A capture file, camera or frame is missing, malformed or inconsistent.

    ``CaptureError(where, problem)`` gives the message ``"<where>: <problem>"``; ``where`` is
    a path (``str`` or ``os.PathLike``) or a label such as ``"camera 400002"``. A single
    argument is taken as the whole message. Newlines are folded so the message stays one line.
    """

    def __init__(self, where: str | os.PathLike, problem: str | None = None):
        where_s = os.fspath(where) if isinstance(where, os.PathLike) else str(where)
        if problem is None:
            message = where_s
        else:
            message = f"{where_s}: {problem}"
        message = " ".join(message.split("\n"))
        super().__init__(message)
        self.where = where_s
        self.problem = problem if problem is not None else where_s
