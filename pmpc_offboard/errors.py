"""Project exceptions. Expected flight outcomes are statuses, not exceptions (docs/design.md)."""


class PmpcError(Exception):
    """Base class of every exception this project raises on purpose."""


class ConfigError(PmpcError, ValueError):
    """A configuration value is out of range or inconsistent; the message names the field."""


class InputError(PmpcError, ValueError):
    """A caller passed a non-finite or out-of-range value to a public API."""


class LinkError(PmpcError):
    """A MAVLink link could not be opened or used (bad URI, port in use, serial missing)."""


class UriError(ConfigError, LinkError):
    """A link URI is malformed or names an unsupported scheme (a usage error about a link)."""


class VehicleError(PmpcError):
    """The vehicle refused or did not answer a command (says what was attempted and the answer)."""


class LogFormatError(PmpcError):
    """A flight log is empty, truncated, of an unknown format or lacks what a replay mode needs."""
