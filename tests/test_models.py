"""The robot models (models/*.sdf) and the helpers of drake_prioctl.models.

Reference numbers come from /work/shared/facts/kuka_params.yaml (copied here so the tests do not
depend on that file): the numpy forward kinematics, the Drake checks of the original iiwa SDF
(``drake_original_sdf``) and of the LWR with mesh-derived inertials
(``drake_derived_mesh_inertials``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pydrake.geometry import (
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    Box,
    ProximityProperties,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import (
    PAPER_Q,
    ROBOTS,
    add_robot,
    get_robot,
    make_parser,
    models_dir,
)

DEG = math.pi / 180.0

# Per-robot reference values from the facts file.
EXPECTED = {
    "lwr4plus": dict(
        flange_paper=(-0.53775, 0.0, 0.38391),
        wrist_paper=(-0.53775, 0.0, 0.46191),
        elbow_paper=(-0.2, 0.0, 0.65691),  # origin of the 4th joint (lwr_a3_joint)
        flange_zero=(0.0, 0.0, 1.1785),
        upper=tuple(d * DEG for d in (170, 120, 170, 120, 170, 120, 170)),
        velocity=tuple(d * DEG for d in (110, 110, 128, 128, 204, 184, 184)),
        effort=(176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0),
        # No published LWR value: the iiwa estimates, joint by joint.
        rotor_inertia=(1.321e-4,) * 5 + (4.54e-5,) * 2,
        gear_ratio=(160.0, 160.0, 160.0, 160.0, 100.0, 160.0, 160.0),
        total_mass=15.1,
        hold_torque=(0.0, -27.948, -0.224, 11.597, -0.39, 0.0, 0.0),
        hold_tol=5e-3,
        # drake_derived_mesh_inertials, without rotor inertia (4 decimals in the facts).
        mass_matrix_diag_no_rotor=(1.1293, 1.6712, 0.4474, 0.4386, 0.0093, 0.0033, 0.0002),
        mass_matrix_diag_with_rotor=None,
        elbow_radius=0.06,
    ),
    "iiwa14": dict(
        flange_paper=(0.55641, 0.0, 0.397731),
        wrist_paper=(0.55641, 0.0, 0.523731),
        elbow_paper=(0.21, 0.0, 0.723731),  # origin of iiwa_joint_4
        flange_zero=(0.0, 0.0, 1.306),
        upper=tuple(d * DEG for d in (170, 120, 170, 120, 170, 120, 175)),
        velocity=tuple(d * DEG for d in (85, 85, 100, 75, 130, 135, 135)),
        effort=(320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0),
        rotor_inertia=(1.321e-4,) * 5 + (4.54e-5,) * 2,
        gear_ratio=(160.0, 160.0, 160.0, 160.0, 100.0, 160.0, 160.0),
        total_mass=30.61,
        hold_torque=(0.0, -48.1, -0.426, 19.935, -0.618, 0.0, 0.0),
        hold_tol=1e-2,
        mass_matrix_diag_no_rotor=(2.0416, 2.9673, 0.8343, 0.8241, 0.0211, 0.0168, 0.001),
        # drake_original_sdf (the RobotLocomotion/models file, rotor inertia included).
        mass_matrix_diag_with_rotor=(5.4234, 6.3491, 4.216, 4.2058, 1.3421, 1.1791, 1.1632),
        elbow_radius=0.07,
    ),
}

PLANT_CONFIG = MultibodyPlantConfig(
    time_step=1e-3,
    discrete_contact_approximation="sap",
    contact_model="hydroelastic_with_fallback",
)


@dataclasses.dataclass
class Setup:
    """One robot welded to the world in a plant + scene graph diagram, at the paper q."""

    name: str
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    context: Context  # the diagram's context
    plant_context: Context
    instance: object


def build(name: str, add_env=None) -> Setup:
    """Build robot ``name`` (plus what ``add_env(plant)`` registers), at the paper q."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(PLANT_CONFIG, builder)
    instance = add_robot(plant, name)
    if add_env is not None:
        add_env(plant)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, instance, np.array(PAPER_Q))
    return Setup(name, diagram, plant, scene_graph, context, plant_context, instance)


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def setup(request) -> Setup:
    return build(request.param)


def frame_pose(s: Setup, frame: str) -> RigidTransform:
    return s.plant.GetFrameByName(frame, s.instance).CalcPoseInWorld(s.plant_context)


def actuators(s: Setup):
    return [s.plant.get_joint_actuator(i) for i in s.plant.GetJointActuatorIndices(s.instance)]


def mass_matrix_without_rotor_inertia(s: Setup) -> np.ndarray:
    """The mass matrix at the paper q with every actuator's rotor inertia set to 0 (on a copy)."""
    plant_context = s.plant.GetMyMutableContextFromRoot(s.context.Clone())
    for a in actuators(s):
        a.SetRotorInertia(plant_context, 0.0)
    return s.plant.CalcMassMatrix(plant_context)


def test_paper_q_flange_and_wrist(setup: Setup):
    """At the paper q the flange and wrist frames sit where the facts' FK puts them, and the
    flange z axis points straight down."""
    exp = EXPECTED[setup.name]
    X_WF = frame_pose(setup, "flange")
    np.testing.assert_allclose(X_WF.translation(), exp["flange_paper"], atol=1e-5)
    np.testing.assert_allclose(X_WF.rotation().matrix()[:, 2], (0.0, 0.0, -1.0), atol=1e-9)
    X_WW = frame_pose(setup, "wrist")
    np.testing.assert_allclose(X_WW.translation(), exp["wrist_paper"], atol=1e-5)


def test_paper_q_flange_rounded(setup: Setup):
    """The rounded numbers of the brief: LWR flange (-0.5378, 0, 0.3839), iiwa (0.5564, 0,
    0.3977) within 1 mm."""
    rounded = {"lwr4plus": (-0.5378, 0.0, 0.3839), "iiwa14": (0.5564, 0.0, 0.3977)}
    p = frame_pose(setup, "flange").translation()
    np.testing.assert_allclose(p, rounded[setup.name], atol=1e-3)


def test_zero_q_flange():
    """At q = 0 (candle) the flange is straight above the base: LWR at 1.1785 m, iiwa at
    1.306 m, z axis up."""
    for name in ROBOTS:
        s = build(name)
        s.plant.SetPositions(s.plant_context, s.instance, np.zeros(7))
        X_WF = frame_pose(s, "flange")
        np.testing.assert_allclose(X_WF.translation(), EXPECTED[name]["flange_zero"], atol=1e-9)
        np.testing.assert_allclose(X_WF.rotation().matrix()[:, 2], (0.0, 0.0, 1.0), atol=1e-9)


def test_names_sizes_and_limits(setup: Setup):
    """7 positions and 7 actuators, one per named joint in order; position, velocity and effort
    limits parsed as in the facts; joint damping 0."""
    robot = get_robot(setup.name)
    plant = setup.plant
    exp = EXPECTED[setup.name]
    assert plant.num_positions() == 7
    assert plant.num_velocities() == 7
    assert plant.num_actuators() == 7
    for link in (robot.base_link, *robot.links):
        assert plant.HasBodyNamed(link, setup.instance)
    joints = [plant.GetJointByName(j, setup.instance) for j in robot.joints]
    assert [j.type_name() for j in joints] == ["revolute"] * 7
    assert [j.position_start() for j in joints] == list(range(7))
    assert [a.joint().name() for a in actuators(setup)] == list(robot.joints)
    for j, upper, vmax in zip(joints, exp["upper"], exp["velocity"], strict=True):
        np.testing.assert_allclose(j.position_upper_limits(), [upper], rtol=1e-10)
        np.testing.assert_allclose(j.position_lower_limits(), [-upper], rtol=1e-10)
        np.testing.assert_allclose(j.velocity_upper_limits(), [vmax], rtol=1e-10)
        assert j.default_damping() == 0.0
    effort = [a.effort_limit() for a in actuators(setup)]
    np.testing.assert_array_equal(effort, exp["effort"])


def test_iiwa_acceleration_limits():
    """The iiwa carries Drake's acceleration limits (drake:acceleration) from the facts."""
    s = build("iiwa14")
    np.testing.assert_allclose(
        s.plant.GetAccelerationUpperLimits(), (8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72)
    )


def test_rotor_inertia_and_gear_ratio(setup: Setup):
    """drake:rotor_inertia and drake:gear_ratio are parsed per actuator, and the reflected
    inertia G^2*Jm is exactly what they add to the mass matrix diagonal."""
    exp = EXPECTED[setup.name]
    acts = actuators(setup)
    np.testing.assert_allclose([a.default_rotor_inertia() for a in acts], exp["rotor_inertia"])
    np.testing.assert_allclose([a.default_gear_ratio() for a in acts], exp["gear_ratio"])
    M = setup.plant.CalcMassMatrix(setup.plant_context)
    M0 = mass_matrix_without_rotor_inertia(setup)
    reflected = np.array(exp["gear_ratio"]) ** 2 * np.array(exp["rotor_inertia"])
    np.testing.assert_allclose(M - M0, np.diag(reflected), atol=1e-12)


def test_total_mass(setup: Setup):
    """Total mass including the base link: LWR 15.1 kg, iiwa 30.61 kg."""
    mass = setup.plant.CalcTotalMass(setup.plant_context, [setup.instance])
    assert mass == pytest.approx(EXPECTED[setup.name]["total_mass"], abs=1e-9)


def test_mass_matrix_at_paper_q(setup: Setup):
    """The mass matrix at the paper q is symmetric positive definite, and its diagonal matches
    the facts' Drake checks (LWR: mesh-derived inertials without rotor inertia, which also checks
    the products of inertia; iiwa: the original Drake SDF, with and without rotor inertia)."""
    exp = EXPECTED[setup.name]
    M = setup.plant.CalcMassMatrix(setup.plant_context)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M).min() > 1.0  # the reflected rotor inertia dominates
    if exp["mass_matrix_diag_with_rotor"] is not None:
        np.testing.assert_allclose(np.diag(M), exp["mass_matrix_diag_with_rotor"], atol=1e-4)
    M0 = mass_matrix_without_rotor_inertia(setup)
    assert np.linalg.eigvalsh(M0).min() > 0.0
    np.testing.assert_allclose(np.diag(M0), exp["mass_matrix_diag_no_rotor"], atol=1e-4)


def test_gravity_torque_at_paper_q(setup: Setup):
    """Gravity torque to hold the paper q matches the facts.

    Sign convention: Drake's CalcGravityGeneralizedForces returns tau_g, the generalized force
    gravity applies (M vdot + C v = tau_g + tau_applied). The torque the motors must apply to hold
    still is therefore -tau_g, and that is what the facts' gravity_torque_to_hold_Nm lists
    (checked: the signs match -tau_g, not tau_g).
    """
    exp = EXPECTED[setup.name]
    tau_g = setup.plant.CalcGravityGeneralizedForces(setup.plant_context)
    np.testing.assert_allclose(-tau_g, exp["hold_torque"], atol=exp["hold_tol"])


def test_every_link_has_collision_geometry_with_proximity_properties(setup: Setup):
    """Every robot link (base included) has a collision geometry with rigid-hydroelastic
    proximity properties, friction, point stiffness and both dissipation models."""
    robot = get_robot(setup.name)
    inspector = setup.scene_graph.model_inspector()
    for link in (robot.base_link, *robot.links):
        body = setup.plant.GetBodyByName(link, setup.instance)
        geometry_ids = setup.plant.GetCollisionGeometriesForBody(body)
        assert geometry_ids, link
        for gid in geometry_ids:
            props = inspector.GetProximityProperties(gid)
            assert props is not None, link
            assert props.HasProperty("hydroelastic", "compliance_type"), link
            assert props.HasProperty("hydroelastic", "resolution_hint"), link
            for prop in (
                "coulomb_friction",
                "point_contact_stiffness",
                "hunt_crossley_dissipation",
                "relaxation_time",
            ):
                assert props.HasProperty("material", prop), (link, prop)


def test_no_self_contact_at_paper_q(setup: Setup):
    """Self-collisions are filtered: no robot geometry pair is a collision candidate, and one
    simulation step at the paper q reports no contact. Not vacuous for the LWR: its link 5 and
    link 7 shapes do overlap at that q (a pair Drake's parent/child filter does not cover)."""
    inspector = setup.scene_graph.model_inspector()
    assert len(inspector.GetCollisionCandidates()) == 0
    if setup.name == "lwr4plus":
        query = setup.scene_graph.get_query_output_port().Eval(
            setup.scene_graph.GetMyContextFromRoot(setup.context)
        )
        (g5,) = setup.plant.GetCollisionGeometriesForBody(
            setup.plant.GetBodyByName("lwr_5_link", setup.instance)
        )
        (g7,) = setup.plant.GetCollisionGeometriesForBody(
            setup.plant.GetBodyByName("lwr_7_link", setup.instance)
        )
        assert query.ComputeSignedDistancePairClosestPoints(g5, g7).distance < 0.0
    context = setup.context.Clone()
    simulator = Simulator(setup.diagram, context)
    simulator.AdvanceTo(1e-3)
    results = setup.plant.get_contact_results_output_port().Eval(
        setup.plant.GetMyContextFromRoot(context)
    )
    assert results.num_point_pair_contacts() == 0
    assert results.num_hydroelastic_contacts() == 0


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_links_touch_the_environment(name: str):
    """The rigid-hydroelastic capsules and cylinders work with SAP + hydroelastic_with_fallback:
    a compliant box resting on the elbow capsules gives hydroelastic contact, a rigid box under
    the flange gives point contact (the fallback), and a simulation step succeeds."""
    exp = EXPECTED[name]

    def add_env(plant: MultibodyPlant) -> None:
        friction = CoulombFriction(0.5, 0.5)
        soft = ProximityProperties()
        AddContactMaterial(10.0, 1e5, friction, soft)
        soft.AddProperty("material", "relaxation_time", 0.01)
        AddCompliantHydroelasticProperties(0.05, 1e6, soft)
        x, y, z = exp["elbow_paper"]
        bottom = z + exp["elbow_radius"] - 0.002  # 2 mm into the top of the elbow
        plant.RegisterCollisionGeometry(
            plant.world_body(),
            RigidTransform([x, y, bottom + 0.05]),
            Box(0.2, 0.2, 0.1),
            "soft_ceiling",
            soft,
        )
        rigid = ProximityProperties()
        AddContactMaterial(10.0, 1e5, friction, rigid)
        rigid.AddProperty("material", "relaxation_time", 0.01)
        x, y, z = exp["flange_paper"]
        top = z + 0.001  # 1 mm above the flange face
        plant.RegisterCollisionGeometry(
            plant.world_body(),
            RigidTransform([x, y, top - 0.025]),
            Box(0.1, 0.1, 0.05),
            "rigid_table",
            rigid,
        )

    s = build(name, add_env)
    simulator = Simulator(s.diagram, s.context)
    simulator.AdvanceTo(1e-3)
    results = s.plant.get_contact_results_output_port().Eval(s.plant_context)
    assert results.num_hydroelastic_contacts() >= 1
    assert results.num_point_pair_contacts() >= 1


def test_unknown_robot_raises_config_error():
    """An unknown robot name raises ConfigError naming the field "robot" (and add_robot does
    so before touching the plant)."""
    with pytest.raises(ConfigError) as info:
        get_robot("ur10")
    assert info.value.field == "robot"
    assert "robot" in str(info.value) and "iiwa14" in str(info.value)
    plant = MultibodyPlant(0.0)
    with pytest.raises(ConfigError):
        add_robot(plant, "lwr")
    assert plant.num_bodies() == 1  # only the world


def test_models_load_offline():
    """The package map resolves package://drake_prioctl/... to <repo>/models from its
    package.xml, and the model files reference nothing remote (no other package, no
    URLs), so parsing needs no network."""
    plant = MultibodyPlant(0.0)
    parser = make_parser(plant)
    assert parser.package_map().GetPath("drake_prioctl") == str(models_dir())
    for robot in ROBOTS.values():
        assert robot.url.startswith("package://drake_prioctl/")
        text = (models_dir() / robot.url.removeprefix("package://drake_prioctl/")).read_text()
        assert "drake_models" not in text
        assert "package://" not in text and "file://" not in text
        assert "http" not in text.replace("http://drake.mit.edu", "")
    (lwr,) = parser.AddModels(url=ROBOTS["lwr4plus"].url)
    (iiwa,) = parser.AddModels(url=ROBOTS["iiwa14"].url)
    assert plant.GetModelInstanceName(lwr) == "lwr4plus"
    assert plant.GetModelInstanceName(iiwa) == "iiwa14"


def test_add_robot_welds_base_at_pose():
    """add_robot welds the base link to the world at X_WB (the base is free in the SDF, so
    without the weld the plant would have 7 extra floating-base positions)."""
    X_WB = RigidTransform([0.3, -0.2, 0.75])
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(PLANT_CONFIG, builder)
    instance = add_robot(plant, "iiwa14", X_WB)
    plant.Finalize()
    assert plant.num_positions() == 7
    context = plant.CreateDefaultContext()
    base = plant.GetFrameByName("iiwa_link_0", instance).CalcPoseInWorld(context)
    np.testing.assert_allclose(base.translation(), X_WB.translation(), atol=1e-12)
    flange = plant.GetFrameByName("flange", instance).CalcPoseInWorld(context)
    np.testing.assert_allclose(flange.translation(), (0.3, -0.2, 0.75 + 1.306), atol=1e-9)
