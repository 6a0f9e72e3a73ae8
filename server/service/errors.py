"""The session's refusals besides bad values (`server.errors.UserInputError`, HTTP 422) and unknown names
(`server.service.specs.NotFound`, 404)."""


class Conflict(Exception):
    """A command that does not fit the session's state: step while running, restore of a snapshot of
    another truck, a fault on a target that has one (HTTP 409)."""
