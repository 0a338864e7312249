"""Frozen dataclass records built without their generated ``__init__``, for the per-tick path.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``; the controller
builds several records every tick (`ArmDynamics`, each task's `TaskKinematics`, each `Level` of
the compiled hierarchy, the `HierarchySnapshot`). `record` makes the same object — same class,
same instance ``__dict__``, still frozen — faster. The numpy reference builds its records with
their constructors; tests/test_controller_fast_paths.py holds each kind equal to its constructor.
"""


def record(cls, /, **fields):
    """``cls(**fields)`` for a frozen dataclass `cls` with no ``__post_init__``, every field
    given."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj
