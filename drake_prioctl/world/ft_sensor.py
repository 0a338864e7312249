"""The tool's 6-axis force/torque sensor: the weld reaction force, the tool weight removed."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem, ValueProducer

from drake_prioctl.errors import ConfigError
from drake_prioctl.filters import filter_pole


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors, written out: np.cross costs far more than the arithmetic here."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


class ForceTorqueSensor(LeafSystem):
    """f_f, the wrench the tool exerts on the environment, at the tip-sphere centre, in world.

    The weld joint between the flange (parent) and the tool (child) is the sensor. The plant
    reports F_CJc_Jc: the spatial force the flange applies to the tool at the joint's child frame
    (the flange origin), expressed in that frame — measured on drake 1.51.1 in two poses: R_WJc F
    is the tool's weight, upward. With the tool nearly static, F + W_g + W_c = 0 (W_g its weight,
    W_c the contact on it, all in world), so the wrench on the environment is
    f_f = −W_c = F + W_g; it is shifted from the flange origin to the tip centre, where a
    sphere's normal force acts (eq 1's f_f, with the sign of docs/paper_readings.md: pressing
    down on a panel gives f_z < 0). During impacts it differs by the tool's own m·a, as a real
    sensor does.

    Also output, for the observer (eq 21), the generalized force J_fᵀ f_f with J_f the spatial
    Jacobian of the tip centre.

    Timing: the reaction forces are those of the step just taken; before the first step (t = 0)
    Drake reports zero, and the sensor reads zero rather than the tool's weight alone. Without
    filtering the outputs are direct functions of them; with `cutoff_hz` > 0 a first-order
    low-pass filter runs in the periodic update (which sees the step just taken), and the outputs
    read its state. Noise, when asked for, is a deterministic function of the tick (seeded), so
    runs repeat.

    .. pydrake_system::

        name: ForceTorqueSensor
        input_ports:
        - state
        - reaction_forces
        output_ports:
        - wrench_measured
        - force_measured
        - contact_generalized_force_measured

    Args:
        plant: the finalized scene plant holding the tool.
        joint: name of the weld joint that is the sensor.
        tip_frame: name of the frame at the tip-sphere centre.
        time_step: the controller period [s] (filter and noise).
        noise_std: standard deviation of the force noise [N] (torque noise: 0.01 m × that).
        cutoff_hz: low-pass cutoff [Hz]; 0 for none.
        seed: noise seed.
        bias: a constant force offset in the sensor (tool) frame [N], 3 values.
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        joint: str,
        tip_frame: str,
        time_step: float,
        noise_std: float = 0.0,
        cutoff_hz: float = 0.0,
        seed: int = 0,
        bias=(0.0, 0.0, 0.0),
    ):
        super().__init__()
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ConfigError("sensor.noise_std", noise_std, "a number >= 0 [N]")
        if not (np.isfinite(cutoff_hz) and cutoff_hz >= 0):
            raise ConfigError("sensor.cutoff_hz", cutoff_hz, "a number >= 0 [Hz] (0: no filter)")
        self._plant = plant
        self._ctx = plant.CreateDefaultContext()
        weld = plant.GetJointByName(joint)
        # The reaction forces are listed by joint ordinal: the index among the joints there
        # are, which differs from the JointIndex once a joint was removed (a locked finger
        # becomes a weld) and pydrake has no Joint.ordinal().
        self._joint_index = sum(1 for i in plant.GetJointIndices() if i < weld.index())
        self._tool = weld.child_body()
        self._flange = weld.frame_on_parent()
        self._tip = plant.GetFrameByName(tip_frame)
        self._world = plant.world_frame()
        self._mg = self._tool.default_mass() * plant.gravity_field().gravity_vector()
        self._com_T = self._tool.default_com()
        self._h = float(time_step)
        self._noise = float(noise_std)
        self._seed = int(seed)
        self._bias = np.asarray(bias, dtype=float).reshape(3)
        self._alpha = 1.0 - filter_pole(cutoff_hz, self._h) if cutoff_hz > 0 else 0.0
        n = plant.num_velocities()
        self._state_input = self.DeclareVectorInputPort("state", plant.num_positions() + n)
        self._reaction_input = self.DeclareAbstractInputPort(
            "reaction_forces", plant.get_reaction_forces_output_port().Allocate()
        )
        inputs = {
            self.input_port_ticket(self._state_input.get_index()),
            self.input_port_ticket(self._reaction_input.get_index()),
        }
        if self._alpha > 0:
            self._filtered = self.DeclareDiscreteState(6)
            self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
            prerequisites = {self.discrete_state_ticket(self._filtered)} | inputs
        else:
            self._filtered = None
            prerequisites = inputs
        # One reading per tick, shared by the three outputs: [wrench (6), Jᵀ wrench (n)].
        self._reading = self.DeclareCacheEntry(
            description="sensor reading",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(6 + n)), calc=self._calc_reading
            ),
            prerequisites_of_calc=prerequisites,
        )
        ticket = {self._reading.ticket()}
        self.DeclareVectorOutputPort(
            "wrench_measured", 6, lambda c, o: o.SetFromVector(self._reading.Eval(c)[:6]), ticket
        )
        self.DeclareVectorOutputPort(
            "force_measured", 3, lambda c, o: o.SetFromVector(self._reading.Eval(c)[3:6]), ticket
        )
        self.DeclareVectorOutputPort(
            "contact_generalized_force_measured",
            n,
            lambda c, o: o.SetFromVector(self._reading.Eval(c)[6:]),
            ticket,
        )

    @property
    def tool_body(self):
        """The tool: the weld's child body, whose contacts the sensor measures."""
        return self._tool

    def raw_wrench(self, context: Context) -> np.ndarray:
        """f_f at the tip centre in world, [τ (3), f (3)], biased, before noise and filter."""
        plant, ctx = self._plant, self._ctx
        F = self._reaction_input.Eval(context)[self._joint_index]
        if not (np.any(F.rotational()) or np.any(F.translational())):
            # The weld always carries the tool's weight, so an exactly zero reaction means no
            # step has been taken yet (Drake reports zeros before the first): no reading.
            return np.zeros(6)
        plant.SetPositionsAndVelocities(ctx, self._state_input.Eval(context))
        X_WT = self._tool.body_frame().CalcPoseInWorld(ctx)  # the tool frame is Jc
        R_WT = X_WT.rotation().matrix()
        p_W_com = R_WT @ self._com_T  # flange origin = tool origin → COM, in world
        p_W_tip = self._tip.CalcPoseInWorld(ctx).translation() - X_WT.translation()
        f = R_WT @ (F.translational() + self._bias) + self._mg
        tau_flange = R_WT @ F.rotational() + _cross(p_W_com, self._mg)
        tau_tip = tau_flange - _cross(p_W_tip, f)
        return np.concatenate([tau_tip, f])

    def _noisy(self, context: Context, wrench: np.ndarray) -> np.ndarray:
        if self._noise <= 0:
            return wrench
        tick = int(round(context.get_time() / self._h))
        e = np.random.default_rng([self._seed, tick]).standard_normal(6)
        return wrench + self._noise * np.concatenate([0.01 * e[:3], e[3:]])

    def wrench(self, context: Context) -> np.ndarray:
        if self._filtered is not None:
            return context.get_discrete_state(self._filtered).get_value()
        return self._noisy(context, self.raw_wrench(context))

    def _update(self, context: Context, discrete_state) -> None:
        previous = context.get_discrete_state(self._filtered).get_value()
        sample = self._noisy(context, self.raw_wrench(context))
        discrete_state.set_value(self._filtered, previous + self._alpha * (sample - previous))

    def _calc_reading(self, context: Context, value: AbstractValue) -> None:
        w = self.wrench(context)
        self._plant.SetPositionsAndVelocities(self._ctx, self._state_input.Eval(context))
        J = self._plant.CalcJacobianSpatialVelocity(
            self._ctx, JacobianWrtVariable.kV, self._tip, np.zeros(3), self._world, self._world
        )
        value.set_value(np.concatenate([w, J.T @ w]))
