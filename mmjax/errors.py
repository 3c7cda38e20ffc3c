"""Mistakes in what a user gives (a file, a folder, a flag) and how command lines report them.

Every error the project raises for bad input derives from `UserError` (robot files: from
`unimals.robot.RobotError`, which cannot depend on mmjax). Its message names the file or flag
and the problem. A command line wraps its ``main`` in `reports_user_errors`: such an error
ends the command with that one line on stderr and exit status 2, no traceback; anything else
is a bug and keeps its traceback.
"""

from __future__ import annotations

import functools
import sys

from unimals.robot import RobotError


class UserError(ValueError):
    """Bad input from the user; the message says what and where."""


USER_ERRORS = (UserError, RobotError)


def reports_user_errors(main):
    """``main(argv) -> int`` that prints a user error as ``error: MESSAGE`` and returns 2."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except USER_ERRORS as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    return wrapped
