"""User-facing errors: the CLI prints them as one line and exits non-zero, never with a traceback."""


class DmVoError(Exception):
    """A problem with the user's input or environment, with a message that says what to do.

    Messages follow "<file or thing>: <what is wrong>; <what to do>" and fit on one line.
    """

    exit_code = 1
