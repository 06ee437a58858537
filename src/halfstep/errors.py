"""The project's one error root.

Bad input (a malformed command, a bad configuration, a robot that refuses) is
data: it derives from ``HalfstepError`` and becomes an ``ERR`` reply or a clear
message at one boundary. Any other exception is a bug: the shell stops the
motors first and logs it loudly.
"""


class HalfstepError(Exception):
    """Root of every error that halfstep reports to a user rather than crashes on."""


class ProtocolError(HalfstepError):
    """A command line that breaks the language (docs/protocol.md, sections 1-2).

    ``column`` is the 1-based column of the first offending character, or
    ``None`` when the fault belongs to the line as a whole.
    """

    def __init__(self, message: str, column: int | None = None) -> None:
        self.message = message
        self.column = column
        super().__init__(f"column {column}: {message}" if column is not None else message)


class ConfigError(HalfstepError):
    """A configuration file that cannot be used; the message names file and key."""
