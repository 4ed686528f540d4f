"""The project's error base: every error a user can cause or meet carries the exit code the CLI uses.

Stages raise subclasses of these (``class ShardError(DataError)``); the command line maps any ``MarsOpNavError`` to
one line on stderr and ``exit_code``, never a traceback. The Python API lets them propagate unchanged.
"""

from __future__ import annotations


class MarsOpNavError(Exception):
    """Base of every marsopnav error; ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class UserInputError(MarsOpNavError, ValueError):
    """A problem in what the user gave (config key, file, value, option): exit status 2."""

    exit_code = 2


class DataError(MarsOpNavError):
    """A problem found in data on disk (a corrupt or missing shard, an unreadable image): exit status 1."""

    exit_code = 1
