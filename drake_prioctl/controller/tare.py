"""The residual's tare: its offset at rest, as measured at the start of a run, removed."""

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from drake_prioctl.errors import ConfigError


class ResidualTare(LeafSystem):
    """r − r̄, with r̄ the mean of the observer's residual r over [T/2, T), T = `duration`.

    On hardware the residual at rest is not zero: it holds the model's errors (gravity of
    mis-estimated masses, a payload) and static friction. A user who reads r as "the contact"
    — a collision detector, a push estimate — tares it like a force sensor: hold the robot still
    at the start, average r once it has settled (the second half of the window: r converges
    in a few 1/K_obs), subtract that offset from then on. The offset is the model error at
    that posture only, so the tare is good near it. The controller keeps compensating the raw r
    (which is what keeps the tasks exact under model errors); the tared estimate is an output
    for the user and the metrics.

    The running sum and the sample count are the discrete state, so the system has no hidden
    state. During the window the output is r minus the running mean (r before it counts).

    .. pydrake_system::

        name: ResidualTare
        input_ports:
        - external_generalized_force_estimated
        output_ports:
        - contact_generalized_force_estimated

    Args:
        num_velocities: n.
        duration: the tare window from t = 0 [s], > 0; the robot should be at rest in it.
        time_step: the controller period [s].
    """

    def __init__(self, *, num_velocities: int, duration: float, time_step: float):
        super().__init__()
        if not (np.isfinite(duration) and duration > 0):
            raise ConfigError("observer.tare_duration", duration, "a positive time [s]")
        self._n = int(num_velocities)
        self._duration = float(duration)
        self._residual_input = self.DeclareVectorInputPort(
            "external_generalized_force_estimated", self._n
        )
        self._sum = self.DeclareDiscreteState(self._n + 1)  # [Σ r (n), count]
        self.DeclarePeriodicDiscreteUpdateEvent(float(time_step), 0.0, self._update)
        self.DeclareVectorOutputPort(
            "contact_generalized_force_estimated",
            self._n,
            self._calc,
            {
                self.discrete_state_ticket(self._sum),
                self.input_port_ticket(self._residual_input.get_index()),
            },
        )

    def offset(self, context: Context) -> np.ndarray:
        """r̄, the tare so far (zero before the first sample)."""
        memory = context.get_discrete_state(self._sum).get_value()
        count = memory[-1]
        return memory[:-1] / count if count > 0 else np.zeros(self._n)

    def _update(self, context: Context, discrete_state) -> None:
        t = context.get_time()
        if t < 0.5 * self._duration or t >= self._duration:
            return
        memory = context.get_discrete_state(self._sum).get_value()
        r = self._residual_input.Eval(context)
        discrete_state.set_value(self._sum, np.concatenate([memory[:-1] + r, [memory[-1] + 1]]))

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._residual_input.Eval(context) - self.offset(context))
