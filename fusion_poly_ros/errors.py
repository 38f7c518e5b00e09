"""Exceptions shared across the package."""


class UserError(Exception):
    """A problem the user can fix (bad path, bad value, missing file).

    The CLI prints its message without a traceback and exits with status 2.
    """
