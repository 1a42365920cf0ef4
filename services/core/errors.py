"""The one exception root of locoman, and its subclasses.

Every error the package raises on purpose derives from :class:`LocomanError`, so a service can catch
"anything locoman rejected" with one ``except`` while letting genuine bugs (``TypeError`` from a wrong
call, ...) through. Messages list the valid options and carry the evidence (the offending value).
"""

from __future__ import annotations

__all__ = ["LocomanError", "InvalidParameter"]


class LocomanError(Exception):
    """Root of every exception raised on purpose by locoman."""


class InvalidParameter(LocomanError, ValueError):
    """A parameter or input is out of its valid domain (bad shape, non-finite, out of range, unstable).

    Also a ``ValueError`` so that generic callers catching ``ValueError`` keep working.
    """
