"""User-facing errors.

A :class:`VictError` is bad input, not a bug: the command line prints its
message as one line ``vict: error: <message>`` and exits with status 2.
Messages name the file, the problem and the remedy.
"""

from __future__ import annotations

__all__ = ["VictError"]


class VictError(ValueError):
    """Bad input that the user can fix; the message says what, where and how."""
