"""The project's error types: every failure a user can cause is one of these, with a clear message."""


class DanceSynthError(Exception):
    """Base of all errors the add-on reports to the user."""


class WeightsError(DanceSynthError):
    """The weights file is missing, foreign, truncated or has the wrong version/shapes."""


class BVHError(DanceSynthError):
    """A BVH file is malformed; the message names the file and line."""


class AudioError(DanceSynthError):
    """Audio could not be read or decoded."""


class MidiError(DanceSynthError):
    """A MIDI file is malformed or has no notes."""


class MelodyError(DanceSynthError):
    """A melody curve is empty, non-finite or unusable."""


class InputError(DanceSynthError):
    """A parameter is out of range (style, seconds, takes, ...)."""


class DataError(DanceSynthError):
    """Training data is malformed (names the file)."""


class Cancelled(DanceSynthError):
    """The user cancelled a running generation."""
