"""Errors of the simulator that are the user's to fix."""


class EngineFileError(ValueError):
    """A bad engine definition file. The message is one line naming the file and field."""
