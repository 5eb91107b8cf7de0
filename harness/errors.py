"""The exception types of bad input; the CLI turns them into one line and exit code 2."""


class HarnessError(ValueError):
    """Bad input: the message names the input and the problem, on one line."""


class ModelNotFound(HarnessError):
    """A model name is neither procedural, a file, nor on the model search path."""
