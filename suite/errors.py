"""Exception types raised by the engine; each message names the parameter or check and the fix."""


class ObsbenchError(Exception):
    """Base class: an error the user can act on (bad input, refused problem)."""


class UnknownNameError(ObsbenchError, KeyError):
    """A registry lookup for a name that is not registered."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class RegistryCollisionError(ObsbenchError):
    """Two plug-ins registered under one name."""


class ConfigError(ObsbenchError, ValueError):
    """A configuration value is out of range, of the wrong type, or unknown."""


class NonFiniteMapError(ObsbenchError, ValueError):
    """Phi, h or b is not finite at a point of the requested domain."""


class AssumptionError(ObsbenchError):
    """A problem fails a check required by the existence theorem."""


class StoreError(ObsbenchError):
    """A results file that cannot be read, or that holds another experiment's results."""
