"""One error type for bad user input, turned into a one-line message by the CLI helpers."""


class UserError(Exception):
    """Bad input from the user (CLI arguments, paths, files): printed as one line, exit code 2."""
