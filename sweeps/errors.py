"""Errors of the method library that are the user's to fix (one line, names the culprit)."""


class SweepDefinitionError(ValueError):
    """An invalid sweep or schedule definition; the message names the parameter."""


class RecordingError(ValueError):
    """A recording that cannot be analysed; the message names the channel or file."""
