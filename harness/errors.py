"""The one exception type the CLI turns into a one-line message and exit code 2."""


class HarnessError(ValueError):
    """Bad input: the message names the input and the problem, on one line."""
