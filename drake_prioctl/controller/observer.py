"""The generalized-momentum observer of eq 21, discretised for a 1 kHz sampled controller."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.errors import ConfigError
from drake_prioctl.fast import observer_kernel
from drake_prioctl.scenarios import DISCRETISATIONS


class MomentumObserver(LeafSystem):
    """Residual r of the generalized momentum p = M q̇ (eq 21): r → −τ_ext = Σ Jᵀ F (eq 22).

    Eq 21 reads r = K_obs [p − ∫(τ + Cᵀq̇ − g − J_fᵀ f_f + r) dσ], so that ṙ = −K_obs (r + τ_ext)
    (eq 22): r is a first-order low-pass estimate of the generalized force that accidental contacts
    apply to the robot. The intentional tool contact J_fᵀ f_f is measured and excluded, so a force
    task is not mistaken for a push. In Drake's terms −g is `CalcGravityGeneralizedForces` (τ_g) and
    τ is the actuation the plant actually applied (after effort clamping), read from its
    `net_actuation` port — not the command.

    It reads the robot's dynamics at the estimated state (q, q̇, M, C q̇, τ_g, Ṁ) from an
    `ArmDynamicsSystem`, which computes them once per tick for every reader.

    Timing (measured on drake 1.51.1): the discrete plant steps before the other systems'
    periodic updates of the same tick, so the update at tick k sees x(k+1) and, on
    `actuation_measured`, τ(k) — the torque applied over the step k → k+1 just taken. The update
    integrates that step and stores r(k+1); the output is the stored value, so the controller,
    evaluated when the plant takes the next step, uses r(k+1) with x(k+1): no added delay, and no
    direct feedthrough (hence no algebraic loop). An initialization event stores p(0) = M q̇(0).

    Two discretisations of the integral over [t_{k−1}, t_k]:

    - ``"trapezoidal"`` (the paper's Appendix A, eq A.3): the actuation is held over the step, so
      its integral is h τ(k−1) exactly, and so is that of the measured J_fᵀ f_f of the step;
      Cᵀq̇ + τ_g and r by the trapezoidal rule. The
      implicit r(k) solves to r(k) = 2 K (…)/(2 + K h), the form of eq A.3. Cᵀq̇ = Ṁq̇ − C q̇
      (Drake gives C q̇ but not C; Ṁ comes with the dynamics, by a central difference of M).
    - ``"momentum_balance"``: the balance of Drake's own discrete step,
      p(k) − p(k−1) = h (τ + τ_g − C q̇)(k−1) + (M(k) − M(k−1)) q̇(k), which is exact for the
      simulated plant (its M(k)−M(k−1) term is the step's ∫Ṁq̇), and forward Euler for r. It
      needs no Cᵀq̇; the residual is then exactly r(k) = (1 − K h) r(k−1) + K h Σ Jᵀ F.

    p(0) is taken from the initial state (the paper assumes a start at rest, p(0) = 0).

    .. pydrake_system::

        name: MomentumObserver
        input_ports:
        - arm_dynamics
        - actuation_measured
        - contact_generalized_force_measured (optional; zero when unconnected)
        output_ports:
        - external_generalized_force_estimated

    Args:
        num_velocities: nv of the robot.
        gain: K_obs [1/s], a positive scalar (the same gain on every joint) or nv values.
        time_step: the controller period h [s].
        discretisation: one of DISCRETISATIONS.
    """

    def __init__(
        self,
        *,
        num_velocities: int,
        gain,
        time_step: float,
        discretisation: str = "trapezoidal",
    ):
        super().__init__()
        n = int(num_velocities)
        K = np.atleast_1d(np.asarray(gain, dtype=float))
        if K.size == 1:
            K = np.full(n, float(K[0]))
        if K.shape != (n,) or not np.all(np.isfinite(K)) or np.any(K <= 0):
            raise ConfigError("observer.gain", gain, f"a positive number or {n} positive numbers")
        if not (np.isfinite(time_step) and time_step > 0):
            raise ConfigError("time_step", time_step, "a positive period in seconds")
        if np.any(K * time_step >= 1.0):
            raise ConfigError(
                "observer.gain", gain, f"K_obs * time_step < 1 (K_obs < {1.0 / time_step:g} 1/s)"
            )
        if discretisation not in DISCRETISATIONS:
            raise ConfigError(
                "observer.discretisation", discretisation, f"one of {DISCRETISATIONS}"
            )
        self._n = n
        self._K = K
        self._h = float(time_step)
        self._trapezoidal = discretisation == "trapezoidal"
        self.gain = K
        self._no_contact = np.zeros(n)
        self.discretisation = discretisation
        observer_kernel.available()  # compile or load the compiled step now, not in a tick

        self._dynamics_input = self.DeclareAbstractInputPort(
            "arm_dynamics", AbstractValue.Make(None)
        )
        self._actuation_input = self.DeclareVectorInputPort("actuation_measured", n)
        self._contact_input = self.DeclareVectorInputPort("contact_generalized_force_measured", n)
        # State: [initialized, p(0) (n), I(k) (n), r(k) (n), β(k) (n), M(k) (n*n)] where β is the
        # state-dependent integrand of the chosen discretisation.
        self._layout = np.cumsum([1, n, n, n, n, n * n])
        self._memory = self.DeclareDiscreteState(int(self._layout[-1]))
        self._r_slot = slice(int(self._layout[2]), int(self._layout[3]))  # r(k) in the memory
        self._residual_output = self.DeclareVectorOutputPort(
            "external_generalized_force_estimated",
            n,
            self._calc_residual,
            prerequisites_of_calc={self.discrete_state_ticket(self._memory)},
        )
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    def _split(self, memory: np.ndarray):
        a, b, c, d, e, _ = self._layout
        n = self._n
        return (
            memory[0],
            memory[a:b],
            memory[b:c],
            memory[c:d],
            memory[d:e],
            memory[e:].reshape(n, n),
        )

    def _terms(self, dynamics):
        """p, β and M of one tick, with β the discretisation's state-dependent integrand."""
        M, v = dynamics.M, dynamics.v
        if self._trapezoidal:
            if dynamics.M_dot is None:
                raise ConfigError(
                    "arm_dynamics.M_dot", None, "Ṁ for the trapezoidal observer (with_M_dot=True)"
                )
            beta = dynamics.M_dot @ v - dynamics.Cv + dynamics.tau_g  # Cᵀq̇ − g
        else:
            beta = dynamics.tau_g - dynamics.Cv
        return M @ v, beta, M

    def _contact(self, context: Context) -> np.ndarray:
        if self._contact_input.HasValue(context):
            return self._contact_input.Eval(context)
        return self._no_contact  # never written: `step` and `reference_step` only read it

    def _initial_memory(self, context: Context) -> np.ndarray:
        p, beta, M = self._terms(self._dynamics_input.Eval(context))
        zeros = np.zeros(self._n)
        return np.concatenate([[1.0], p, zeros, zeros, beta, M.reshape(-1)])

    def step(self, memory: np.ndarray, dynamics, tau: np.ndarray, contact: np.ndarray):
        """The memory after one step, from the memory before it, the dynamics at the state x(k+1)
        reached, the actuation τ(k) applied over the step and the measured contact generalized
        force. Runs the compiled `observer_kernel` when the JIT is on, else `reference_step`."""
        if not observer_kernel.available():
            return self.reference_step(memory, dynamics, tau, contact)
        M_dot = dynamics.M_dot
        if self._trapezoidal and M_dot is None:
            self._terms(dynamics)  # raises the ConfigError
        return observer_kernel.step(
            memory,
            dynamics.M,
            dynamics.v,
            dynamics.M if M_dot is None else M_dot,
            dynamics.Cv,
            dynamics.tau_g,
            tau,
            contact,
            self._K,
            self._h,
            self._trapezoidal,
        )

    def reference_step(self, memory: np.ndarray, dynamics, tau: np.ndarray, contact: np.ndarray):
        """`step` in numpy: the reference the compiled kernel is tested against."""
        _, p0, I_prev, r_prev, beta_prev, M_prev = self._split(memory)
        p, beta, M = self._terms(dynamics)
        h, K = self._h, self._K
        # The actuation and the measured contact are held over the step: their integral is
        # exactly h (τ − J_fᵀ f_f) of the step just taken. Only the state-dependent terms β use
        # the trapezoid (or the balance). Averaging the contact like β — or taking it one step
        # late — leaves h/2 (c(k+1) − c(k)) in r; with stiff stick friction c alternates each
        # step, and the compensation fed that back as a period-2 force oscillation.
        tau = tau - contact
        if self._trapezoidal:
            known = I_prev + h * tau + 0.5 * h * (beta_prev + beta) + 0.5 * h * r_prev
            r = 2.0 * K * (p - p0 - known) / (2.0 + K * h)
            I = known + 0.5 * h * r
        else:
            I = I_prev + h * tau + h * beta_prev + (M - M_prev) @ dynamics.v + h * r_prev
            r = K * (p - p0 - I)
        return np.concatenate([[1.0], p0, I, r, beta, M.reshape(-1)])

    def _initialize(self, context: Context, discrete_state) -> None:
        discrete_state.set_value(self._memory, self._initial_memory(context))

    def _update(self, context: Context, discrete_state) -> None:
        memory = context.get_discrete_state().value(self._memory)
        if memory[0] < 0.5:  # a context that skipped the initialization event
            discrete_state.set_value(self._memory, self._initial_memory(context))
            return
        dynamics = self._dynamics_input.Eval(context)
        tau = self._actuation_input.Eval(context)
        discrete_state.set_value(
            self._memory, self.step(memory, dynamics, tau, self._contact(context))
        )

    def _calc_residual(self, context: Context, output) -> None:
        output.SetFromVector(context.get_discrete_state().value(self._memory)[self._r_slot])
