"""The one exception type for mistakes a user can make (bad path, unknown name, bad value).

The CLI prints its message on one line without a traceback and exits non-zero, so messages
must say what is wrong and where (file, element, value, allowed range).
"""


class RimbenchError(Exception):
    """A user-facing error with a one-line message."""
