"""The project's exceptions: each names the bad field, the value and what was expected."""


class PrioctlError(Exception):
    """Base class of every error this package raises on purpose."""


def plain(value):
    """`value` with numpy scalars and arrays turned into plain Python numbers and lists, so a
    message shows 0.0, not np.float64(0.0)."""
    if isinstance(value, dict):
        return {plain(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(plain(v) for v in value)
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # numpy array or scalar
        return plain(value.tolist())
    return value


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
        shown = plain(value)
        super().__init__(" ".join(f"{prefix}{field}: got {shown!r}, expected {expected}".split()))


class HierarchyError(PrioctlError, ValueError):
    """The task stack cannot be prioritized: no null space left, or a level is rank-deficient."""


class SimulationDiverged(PrioctlError):
    """The simulation failed: a non-finite torque or state, or a Drake solver failure.

    `t` is the simulated time of the failure [s], `reason` one line; `metrics` and `log` hold
    the run up to the failure (also written to the output folder when there is one).
    """

    def __init__(self, t: float, reason: str, metrics: dict | None = None, log=None):
        self.t = float(t)
        self.reason = reason
        self.metrics = metrics
        self.log = log
        super().__init__(f"simulation diverged at t = {self.t:.4f} s: {reason}")


def caused_by_interrupt(error: BaseException) -> bool:
    """Whether a KeyboardInterrupt lies in `error`'s chain of causes: numba re-raises a Ctrl-C
    that arrives inside a compiled kernel as a SystemError caused by it."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False
