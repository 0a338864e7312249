"""Joint PD plus inverse dynamics toward q_d (`joint_pd_id`): Drake's InverseDynamicsController."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_prioctl.baselines.common import joint_gains


class JointPdInverseDynamics(Diagram):
    """τ = M(q)(K_p q̃ − K_d q̇) + C q̇ + g by Drake's C++ InverseDynamicsController toward q_d.

    Equivalent stiffness: with the same K_p [1/s²] on every joint, a static force F at a task
    point deflects it by δx = J M⁻¹Jᵀ F / K_p = Λ⁻¹F / K_p, the stiffness K_p Λ of eq 24's task
    with that K_p; likewise K_d. So the joint gains are level 1's K_p and K_d (their mean when
    they differ per axis). There is no null-space compliance: every joint holds q_d.

    .. pydrake_system::

        name: JointPdInverseDynamics
        input_ports:
        - state_estimated
        output_ports:
        - generalized_force_commanded

    Args:
        plant: the controller's nominal model of the robot and tool (`scene.make_model_plant`;
            contact-free), used only for the inverse dynamics and kept by this diagram.
        q_desired: q_d [rad], (nv,).
        kp: joint K_p [1/s²], scalar or (nv,).
        kd: joint K_d [1/s], scalar or (nv,).
    """

    def __init__(self, *, plant: MultibodyPlant, q_desired, kp, kd):
        super().__init__()
        n = plant.num_velocities()
        q_desired = np.asarray(q_desired, dtype=float).reshape(-1)
        self.kp = joint_gains("levels[0].tasks[*].kp", kp, n)
        self.kd = joint_gains("levels[0].tasks[*].kd", kd, n)
        self.q_desired = q_desired
        self.plant = plant
        builder = DiagramBuilder()
        idc = builder.AddNamedSystem(
            "inverse_dynamics",
            InverseDynamicsController(
                robot=plant,
                kp=self.kp,
                ki=np.zeros(n),
                kd=self.kd,
                has_reference_acceleration=False,
            ),
        )
        target = builder.AddNamedSystem(
            "state_desired", ConstantVectorSource(np.r_[q_desired, np.zeros(n)])
        )
        builder.Connect(target.get_output_port(), idc.get_input_port_desired_state())
        builder.ExportInput(idc.get_input_port_estimated_state(), "state_estimated")
        builder.ExportOutput(idc.get_output_port_generalized_force(), "generalized_force_commanded")
        builder.BuildInto(self)
