"""The robot's sensing and actuation path as on the hardware: encoders, velocity estimate, delay.

Each piece sits between the simulated plant and the controller, so the controller reads only
what a real one gets: quantized, noisy joint positions, a velocity differentiated from them and
filtered, and a torque command that reaches the motors some ticks late. Drake's C++ systems do
what fits the event order (`ZeroOrderHold` and `DiscreteTimeDelay` for the command delay, a
discrete `LinearSystem` low-pass filter on the contact force the observer excludes); the Python
systems here are the ones that do not fit or that Drake does not have.

Noise and jitter are deterministic functions of (seed, tick), as in the F/T sensor, so a run with
the same seed repeats bit for bit and the systems hold no hidden state.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from drake_prioctl.errors import ConfigError
from drake_prioctl.filters import filter_pole


def tick_of(context: Context, h: float) -> int:
    """The index of the controller tick at the context's time."""
    return int(round(context.get_time() / h))


def quantize(q: np.ndarray, resolution: float) -> np.ndarray:
    """q rounded to whole encoder counts of `resolution` [rad] (0: unchanged)."""
    if resolution <= 0:
        return q
    return resolution * np.round(q / resolution)


class JointSensing(LeafSystem):
    """The joint encoders and the velocity estimate, sampled once a tick as a real controller is.

    Per tick, from the plant's state after its step: q_m = res · round((q + σ e)/res) with
    e ~ N(0, 1) drawn from (seed, tick); and either the plant's q̇ ("true") or the discrete
    derivative of q_m through a first-order low-pass filter ("differentiated"):
    v_m(k) = a v_m(k−1) + (1 − a)(q_m(k) − q_m(k−1))/h, a = exp(−2π f_c h). Both are the
    discrete state, updated in the periodic update; the output reads the state.

    Why one Python system rather than Drake's DiscreteDerivative and a LinearSystem filter: in
    drake 1.51.1 the discrete plant steps before the other systems' updates of the same tick, so
    each sampled stage of a chain of systems sees its predecessor's value of the previous tick
    and adds one tick of lag (measured). Here the whole measurement is taken in one update, and
    the controller, evaluated when the plant takes its next step, reads it with no added delay.
    The observer, which updates after that step, reads it one tick later; the builder gives it
    the torque and the contact of that same earlier step (see station.add_sensing).

    .. pydrake_system::

        name: JointSensing
        input_ports:
        - state
        output_ports:
        - state_measured

    Args:
        num_positions: n (the robot's positions, equal to its velocities).
        resolution: one encoder count [rad]; 0 for exact positions.
        noise_std: σ [rad] of the noise added before quantization.
        differentiate: estimate q̇ from q_m (else pass the plant's q̇ through).
        cutoff_hz: the velocity filter's cutoff [Hz]; 0 for none.
        time_step: the controller period h [s].
        seed: noise seed.
    """

    def __init__(
        self,
        *,
        num_positions: int,
        resolution: float,
        noise_std: float,
        differentiate: bool,
        cutoff_hz: float,
        time_step: float,
        seed,
    ):
        super().__init__()
        if not (np.isfinite(resolution) and resolution >= 0):
            raise ConfigError("sensing.encoder_resolution", resolution, "a number >= 0 [rad]")
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ConfigError("sensing.encoder_noise_std", noise_std, "a number >= 0 [rad]")
        if not (np.isfinite(cutoff_hz) and cutoff_hz >= 0):
            raise ConfigError("sensing.velocity_cutoff_hz", cutoff_hz, "a number >= 0 [Hz]")
        self._n = int(num_positions)
        self._resolution = float(resolution)
        self._noise = float(noise_std)
        self._differentiate = bool(differentiate)
        self._h = float(time_step)
        self._a = filter_pole(cutoff_hz, self._h)
        self._seed = int(seed)
        self._state_input = self.DeclareVectorInputPort("state", 2 * self._n)
        self._measured = self.DeclareDiscreteState(2 * self._n)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclareStateOutputPort("state_measured", self._measured)

    def measure_position(self, q: np.ndarray, tick: int) -> np.ndarray:
        """q_m of the true q at `tick`."""
        if self._noise > 0:
            e = np.random.default_rng([self._seed, tick]).standard_normal(self._n)
            q = q + self._noise * e
        return quantize(q, self._resolution)

    def step(self, measured: np.ndarray, x: np.ndarray, tick: int) -> np.ndarray:
        """[q_m, v_m] at `tick` from the previous [q_m, v_m] and the plant's state x."""
        n = self._n
        q_m = self.measure_position(x[:n], tick)
        if not self._differentiate:
            return np.concatenate([q_m, x[n:]])
        raw = (q_m - measured[:n]) / self._h
        return np.concatenate([q_m, self._a * measured[n:] + (1.0 - self._a) * raw])

    def _initialize(self, context: Context, discrete_state) -> None:
        x = self._state_input.Eval(context)
        q_m = self.measure_position(x[: self._n], 0)
        v = np.zeros(self._n) if self._differentiate else x[self._n :]
        discrete_state.set_value(self._measured, np.concatenate([q_m, v]))

    def _update(self, context: Context, discrete_state) -> None:
        # The update at tick k sees the state x(k+1) the plant has just reached.
        tick = tick_of(context, self._h) + 1
        measured = context.get_discrete_state(self._measured).get_value()
        x = self._state_input.Eval(context)
        discrete_state.set_value(self._measured, self.step(measured, x, tick))


class JitteredDelay(LeafSystem):
    """A command that arrives k + j ticks late, j ∈ {0, …, J} drawn per tick from (seed, tick).

    The last k + J commands are the discrete state, shifted each tick; the output picks one by
    the tick's jitter, so late packets can arrive out of order, as over a network. For a fixed
    delay (J = 0) the builder uses Drake's `DiscreteTimeDelay` instead.

    .. pydrake_system::

        name: JitteredDelay
        input_ports:
        - generalized_force_commanded
        output_ports:
        - generalized_force_delayed

    Args:
        size: n.
        delay_ticks: k ≥ 1.
        jitter_ticks: J ≥ 1.
        time_step: the tick [s].
        seed: jitter seed.
    """

    def __init__(self, *, size: int, delay_ticks: int, jitter_ticks: int, time_step: float, seed):
        super().__init__()
        if delay_ticks < 1:
            raise ConfigError(
                "sensing.command_delay_ticks", delay_ticks, "at least 1 tick when jitter is set"
            )
        self._n = int(size)
        self._k = int(delay_ticks)
        self._jitter = int(jitter_ticks)
        self._h = float(time_step)
        self._seed = int(seed)
        depth = self._k + self._jitter
        self._input = self.DeclareVectorInputPort("generalized_force_commanded", self._n)
        self._buffer = self.DeclareDiscreteState(depth * self._n)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._shift)
        self.DeclareVectorOutputPort(
            "generalized_force_delayed",
            self._n,
            self._calc,
            {self.discrete_state_ticket(self._buffer), self.time_ticket()},
        )

    def delay(self, tick: int) -> int:
        """The delay of the command applied at `tick`, in ticks."""
        j = np.random.default_rng([self._seed, tick]).integers(0, self._jitter + 1)
        return self._k + int(j)

    def _shift(self, context: Context, discrete_state) -> None:
        old = context.get_discrete_state(self._buffer).get_value()
        u = self._input.Eval(context)
        discrete_state.set_value(self._buffer, np.concatenate([u, old[: -self._n]]))

    def _calc(self, context: Context, output: BasicVector) -> None:
        d = self.delay(tick_of(context, self._h))
        buffer = context.get_discrete_state(self._buffer).get_value()
        output.SetFromVector(buffer[(d - 1) * self._n : d * self._n])
