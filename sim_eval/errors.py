"""Errors that are the user's (bad input, flags, files): the CLI prints them
as one line and exits 2. Anything else is a bug and keeps its traceback."""
from __future__ import annotations

from envs.errors import InputError


class UserError(InputError):
    """An error caused by the user's input: printed as one line, exit 2."""
