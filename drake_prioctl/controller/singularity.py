"""The singularity monitor: each level's relative σ per tick, and the events of its passing
near a singularity.
"""

import json

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    EventStatus,
    LeafSystem,
)

from drake_prioctl.fast import safety_kernel


def track_singular(memory: np.ndarray, sigma: np.ndarray, t: float, threshold: float) -> np.ndarray:
    """One tick of the singularity events: per level [active, start, min σ] (pure).

    A level is in an event while its relative σ_min is below `threshold`; the event keeps its
    start time and the smallest σ seen, until σ comes back above the threshold.
    """
    m = memory.reshape(-1, 3).copy()
    below = sigma < threshold
    starting = below & (m[:, 0] < 0.5)
    m[starting, 1] = t
    m[starting, 2] = sigma[starting]
    m[below, 2] = np.minimum(m[below, 2], sigma[below])
    m[:, 0] = below
    return m.reshape(-1)


def closed_events(before: np.ndarray, after: np.ndarray, t: float) -> list[dict]:
    """The events that `track_singular` ended this tick (active in `before`, not in `after`), as
    {level (1-based), start, end, min_sigma}; `end` is the first tick back above the threshold."""
    a, b = before.reshape(-1, 3), after.reshape(-1, 3)
    return [
        {"level": int(k) + 1, "start": float(a[k, 1]), "end": float(t), "min_sigma": float(a[k, 2])}
        for k in np.flatnonzero((a[:, 0] > 0.5) & (b[:, 0] < 0.5))
    ]


def event_list(closed, memory: np.ndarray, t: float) -> list[dict]:
    """Every event so far, by start time: the `closed` ones and those still open at time `t`
    (their `end` is `t`)."""
    still = closed_events(memory, np.zeros_like(memory), t)  # every open event, ending at t
    return sorted([*closed, *still], key=lambda e: (e["start"], e["level"]))


class SingularityMonitor(LeafSystem):
    """Every level's conditioning and its singularity events, each tick (Remark 4).

    Reads each level's relative σ_min (`Level.sigma`, set by the hierarchy's singularity
    handling) and keeps, per level, whether it is in an event (σ below `threshold`), when the
    event started and the smallest σ so far, in its discrete state (`track_singular`), and the
    events that have ended in its abstract state (`closed_events`, kept as JSON text: pydrake
    deep-copies a Python object held in the state at every unrestricted update, that is every
    tick, while a str is copied in C++; JSON writes each float by its repr, so it reads back
    exactly). A lower level that loses
    rank to the levels above shows here: none vanishes silently.

    .. pydrake_system::

        name: SingularityMonitor
        input_ports:
        - hierarchy
        output_ports:
        - relative_sigma_estimated
        - singularity_events_estimated

    `singularity_events_estimated` is the list of events so far, each a dict {level, start,
    end, min_sigma} (an open event ends at the context's time): metrics.json's
    `singularity.events` is this port at the end of the run.

    Args:
        num_levels: the task levels (l − 1).
        threshold: the relative σ below which a level is singular (hierarchy.singular_start).
        time_step: the controller period [s].
    """

    def __init__(self, *, num_levels: int, threshold: float, time_step: float):
        super().__init__()
        self._levels = int(num_levels)
        self._threshold = float(threshold)
        self._compiled = safety_kernel.available()
        self._hierarchy = self.DeclareAbstractInputPort("hierarchy", AbstractValue.Make(None))
        self._memory = self.DeclareDiscreteState(3 * self._levels)
        self._closed = self.DeclareAbstractState(AbstractValue.Make("[]"))
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(time_step), 0.0, self._update)
        # The same update as a forced event, which a simulation never triggers: `bench` times
        # the tick's updates with it (pydrake offers no call for one periodic unrestricted event).
        self.DeclareForcedUnrestrictedUpdateEvent(self._forced_update)
        self.DeclareVectorOutputPort(
            "relative_sigma_estimated",
            self._levels,
            self._calc_sigma,
            prerequisites_of_calc={self.input_port_ticket(self._hierarchy.get_index())},
        )
        self.DeclareAbstractOutputPort(
            "singularity_events_estimated",
            lambda: AbstractValue.Make([]),
            self._calc_events,
            prerequisites_of_calc={
                self.discrete_state_ticket(self._memory),
                self.abstract_state_ticket(self._closed),
                self.time_ticket(),
            },
        )

    def _sigma(self, context: Context) -> np.ndarray:
        levels = self._hierarchy.Eval(context).hierarchy.levels[: self._levels]
        return np.array([level.sigma for level in levels])

    def _calc_sigma(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._sigma(context))

    def _calc_events(self, context: Context, output) -> None:
        memory = context.get_discrete_state().value(self._memory)
        closed = json.loads(context.get_abstract_state(self._closed).get_value())
        output.set_value(event_list(closed, memory, context.get_time()))

    def _forced_update(self, context: Context, state) -> EventStatus:
        self._update(context, state)
        return EventStatus.Succeeded()

    def _update(self, context: Context, state) -> None:
        memory = context.get_discrete_state().value(self._memory)
        sigma = self._sigma(context)
        if self._compiled:
            quiet = safety_kernel.monitor_quiet(sigma, memory, self._threshold)
        else:
            quiet = sigma.min() >= self._threshold and not memory[::3].any()
        if quiet:
            # No event open and none starting: `track_singular` would return `memory` as it is,
            # and the framework hands this update a copy of the state.
            return
        t = context.get_time()
        after = track_singular(memory, sigma, t, self._threshold)
        ended = closed_events(memory, after, t)
        state.get_mutable_discrete_state(self._memory).set_value(after)
        if ended:
            closed = json.loads(context.get_abstract_state(self._closed).get_value())
            state.get_mutable_abstract_state(self._closed).set_value(json.dumps(closed + ended))
