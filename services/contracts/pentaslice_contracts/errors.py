"""Typed errors whose message is a reason a user can act on.

The CLI prints ``str(error)`` on one line and exits 2; the API maps them to problem+json 4xx.
"""


class PentasliceError(Exception):
    """Base of every error caused by the user's input (file, settings, profile)."""

    kind = "input"

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class InputError(PentasliceError):
    """A file that cannot be read: missing, unreadable, truncated or of an unknown format."""

    kind = "input"


class MeshError(PentasliceError):
    """A model that was read but cannot be printed: no triangles, zero volume, too large..."""

    kind = "mesh"


class SettingsError(PentasliceError):
    """A setting or profile value that is unknown, malformed or out of range."""

    kind = "settings"
