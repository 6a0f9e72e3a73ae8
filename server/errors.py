"""The exception types for input a user got wrong (the CLI and the API show their text alone), and the bound
on that text: a message echoes what it was given, and what it was given can be large."""

MESSAGE_MAX_CHARS = 2000


class UserInputError(ValueError):
    """Bad input from a user or a file: the message names the field and what is allowed."""


class NotFound(UserInputError):
    """A named thing that does not exist, or lies outside the folder it may be looked for in (HTTP 404)."""


def bounded(message: str, limit: int = MESSAGE_MAX_CHARS) -> str:
    """`message` cut to `limit` characters, saying how many more there were."""
    if len(message) <= limit:
        return message
    return f"{message[:limit]}… ({len(message) - limit} characters more)"
