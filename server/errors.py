"""The one exception type for input a user got wrong: the CLI and the API show its text alone."""


class UserInputError(ValueError):
    """Bad input from a user or a file: the message names the field and what is allowed."""
