"""Exception types raised by the engine; each message names the parameter or check and the fix."""


class ObsbenchError(Exception):
    """Base class: an error the user can act on (bad input, refused problem)."""


class UnknownNameError(ObsbenchError, KeyError):
    """A registry lookup for a name that is not registered."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class ConfigError(ObsbenchError, ValueError):
    """A configuration value is out of range, of the wrong type, or unknown."""


class NonFiniteMapError(ObsbenchError, ValueError):
    """Phi, h or b is not finite at a point of the requested domain."""


class AssumptionError(ObsbenchError):
    """A problem fails a check required by the existence theorem."""


class StoreError(ObsbenchError):
    """A results file that cannot be read, or that holds another experiment's results."""


def require_integer(name: str, value: object, minimum: int = 1, maximum: int | None = None, hint: str = "") -> int:
    """``value`` if it is an int (not a bool) within [minimum, maximum]; else a ConfigError naming ``name``."""
    integer = isinstance(value, int) and not isinstance(value, bool)
    if not integer or value < minimum or (maximum is not None and value > maximum):
        wanted = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        if maximum is not None:
            wanted += f" and at most {maximum}"
        raise ConfigError(f"{name} must be {wanted}{hint}, got {value!r}")
    return value
