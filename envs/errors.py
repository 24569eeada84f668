"""The root of the errors that are the user's: a bad file, flag, option or
path. The CLI prints them as one line and exits 2; any other exception is a
bug and keeps its traceback. Lives at the bottom of the import graph so that
envs, policies and sim_eval can all raise it."""
from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user (one line, CLI exit 2)."""
