"""The project's exceptions: each names the bad field, the value and what was expected."""


class PrioctlError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(PrioctlError, ValueError):
    """A scenario or constructor argument is invalid.

    Raised before any simulation starts. The message names the field, the value and what was
    expected, on one line; `where` (a file and line, e.g. "my.yaml:12") comes first when known.
    """

    def __init__(self, field: str, value, expected: str, *, where: str = ""):
        self.field = field
        self.value = value
        self.expected = expected
        self.where = where
        prefix = f"{where}: " if where else ""
        super().__init__(" ".join(f"{prefix}{field}: got {value!r}, expected {expected}".split()))


class HierarchyError(PrioctlError, ValueError):
    """The task stack cannot be prioritized: no null space left, or a level is rank-deficient."""
