"""Exception hierarchy of fg_handeye.

Every error the project raises on purpose derives from :class:`HandEyeError`;
the CLI maps each class to an exit code (see ``cli.py``) and prints ``str(e)``
as one line.  Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class HandEyeError(Exception):
    """Root of the project's errors (CLI exit code 1)."""

    exit_code = 1


class InvalidInputError(HandEyeError, ValueError):
    """Unreadable file, wrong field, inconsistent values (CLI exit code 2)."""

    exit_code = 2


class DegenerateMotionError(HandEyeError):
    """The data cannot determine the answer: too few or degenerate motions (exit code 3)."""

    exit_code = 3


class OptimizationError(HandEyeError):
    """The refinement diverged or did not converge (exit code 1)."""

    exit_code = 1
