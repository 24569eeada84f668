"""The policies' user errors, below the registry and the remote client."""
from __future__ import annotations

from envs.errors import InputError


class PolicyError(InputError):
    """A policy that cannot be named, found or built: one line, CLI exit 2."""
