"""The one base class of the errors that the CLI reports as a one-line message (exit code 2)."""


class L2WorldError(Exception):
    """Bad input: a name, file, key or value that l2world cannot use as given."""
