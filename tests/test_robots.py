"""Robot descriptions (drake_prioctl/robots/): a user's own URDF or SDF as `robot:`, and every
way one can be wrong refused before simulating — exit 2, one stderr line naming the field, the
value and what was expected.

The arm here is a small URDF written by the test (three revolute joints, a flange link), so
these tests need nothing beyond the package; tests/test_arms.py runs the real third-party arms.
"""

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.cli import main
from drake_prioctl.errors import ConfigError
from drake_prioctl.models import PAPER_Q, add_robot, get_robot, make_model_plant, make_parser
from drake_prioctl.robots.model_text import to_obj
from drake_prioctl.scenario_world import LinkErrorConfig, RobotErrorsConfig
from drake_prioctl.world.scene import add_true_robot


def _link(name: str, mass: str = "1.0", inertia: str = 'ixx="0.01" iyy="0.01" izz="0.01"') -> str:
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 0.1"/><mass value="{mass}"/>'
        f'<inertia {inertia} ixy="0" ixz="0" iyz="0"/></inertial>'
        f'<collision><geometry><cylinder radius="0.03" length="0.2"/></geometry></collision>'
        "</link>"
    )


def _joint(name: str, parent: str, child: str, axis: str = "0 1 0", kind="revolute") -> str:
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 0.2"/><axis xyz="{axis}"/>'
        f'<limit effort="50" lower="-2.5" upper="2.5" velocity="2"/></joint>'
    )


def _transmission(joint: str, actuator: str) -> str:
    return (
        f'<transmission name="t_{joint}"><type>transmission_interface/SimpleTransmission</type>'
        f'<joint name="{joint}"><hardwareInterface>EffortJointInterface</hardwareInterface>'
        f'</joint><actuator name="{actuator}"/></transmission>'
    )


#: Three revolute joints (z, y, y) and a flange link 0.2 m beyond the last.
ARM = (
    '<?xml version="1.0"?>\n<robot name="toy">\n'
    + "\n".join(_link(n) for n in ("base", "l1", "l2", "l3"))
    + '\n<link name="tip"/>\n'
    + _joint("j1", "base", "l1", "0 0 1")
    + "\n"
    + _joint("j2", "l1", "l2")
    + "\n"
    + _joint("j3", "l2", "l3")
    + '\n<joint name="flange_joint" type="fixed"><parent link="l3"/><child link="tip"/>'
    '<origin xyz="0 0 0.2"/></joint>\n'
    + "\n".join(_transmission(j, f"m{j}") for j in ("j1", "j2", "j3"))
    + "\n</robot>\n"
)
DESCRIPTION = """\
name: toy
model: toy.urdf
base: base
joints: [j1, j2, j3]
flange: tip
frames:
  wrist: {link: l3, xyz: [0.0, 0.0, 0.1]}
home: [0.0, 0.8, 0.8]
"""
#: Flange XY on the toy (2 of its 3 joints), the null space the third.
SCENARIO = """\
name: toy_probe
robot: toy.yaml
duration: 0.05
levels:
  - tasks:
      - {name: flange_xy, kind: position, frame: flange, axes: xy, kp: [400.0], kd: [40.0]}
nullspace: {stiffness: [10.0], damping: 1.0}
observer: {gain: 100.0}
pushes:
  - {body: l2, point: [0.0, 0.0, 0.1], force: [0.0, 5.0, 0.0], start: 0.01, end: 0.04, ramp: 0.01}
"""


def _write(folder, arm: str = ARM, description: str = DESCRIPTION, scenario: str = SCENARIO):
    (folder / "toy.urdf").write_text(arm)
    (folder / "toy.yaml").write_text(description)
    (folder / "probe.yaml").write_text(scenario)
    return folder / "probe.yaml"


def _refused(tmp_path, capsys, *expected: str, **files) -> str:
    """Run the probe with `files` changed; assert exit 2, one stderr line holding `expected`,
    and that nothing was simulated."""
    path = _write(tmp_path, **files)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for piece in expected:
        assert piece in err, err
    assert "Traceback" not in err
    assert not (out / "metrics.json").exists()
    return err


def test_a_users_urdf_runs(tmp_path):
    """A description naming a URDF beside it runs a scenario: three joints controlled, the
    flange and the wrist frames where the description puts them."""
    path = _write(tmp_path)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "metrics.json").exists()
    robot = get_robot(str(tmp_path / "toy.yaml"))
    assert robot.joints == ("j1", "j2", "j3") and robot.links == ("l1", "l2", "l3")
    plant = make_model_plant(robot=str(tmp_path / "toy.yaml"))
    context = plant.CreateDefaultContext()
    flange = plant.GetFrameByName("flange").CalcPoseInWorld(context).translation()
    wrist = plant.GetFrameByName("wrist").CalcPoseInWorld(context).translation()
    np.testing.assert_allclose(flange, [0, 0, 0.8], atol=1e-12)
    np.testing.assert_allclose(wrist, [0, 0, 0.7], atol=1e-12)
    assert list(plant.GetEffortUpperLimits()) == [50.0] * 3


def test_a_bare_urdf_is_a_robot(tmp_path):
    """A URDF given without a description: its moving joints in order, its root link welded,
    the last joint's child the flange, q = 0 the home."""
    (tmp_path / "toy.urdf").write_text(ARM)
    robot = get_robot(str(tmp_path / "toy.urdf"))
    assert robot.joints == ("j1", "j2", "j3") and robot.base_link == "base"
    assert robot.description.flange == "l3" and robot.home == (0.0, 0.0, 0.0)


def test_a_package_named_like_a_folder_above_the_model_needs_no_entry(tmp_path):
    """The ROS layout: package://toy_pkg/... resolves to the folder toy_pkg above the model
    without a `packages` entry, and the simulated plant draws the mesh."""
    (tmp_path / "toy_pkg" / "urdf").mkdir(parents=True)
    (tmp_path / "toy_pkg" / "meshes").mkdir()
    (tmp_path / "toy_pkg" / "meshes" / "tip.obj").write_text(
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    mesh = (
        '<visual><geometry><mesh filename="package://toy_pkg/meshes/tip.obj"/></geometry></visual>'
    )
    model = tmp_path / "toy_pkg" / "urdf" / "toy.urdf"
    model.write_text(ARM.replace('<link name="tip"/>', f'<link name="tip">{mesh}</link>'))
    robot = get_robot(str(model))
    assert dict(robot.packages)["toy_pkg"] == str(tmp_path / "toy_pkg")
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3), DiagramBuilder())
    add_robot(plant, robot)
    plant.Finalize()
    assert plant.GetVisualGeometriesForBody(plant.GetBodyByName("tip"))


def test_lwr_and_iiwa_are_descriptions_and_unchanged():
    """The two models written here are shipped descriptions; the plant they give is the one the
    SDF gave before: the same joints, home (the paper's q_d), mass matrix and limits."""
    for name, base in (("lwr4plus", "lwr_base_link"), ("iiwa14", "iiwa_link_0")):
        robot = get_robot(name)
        assert robot.home == PAPER_Q and robot.base_link == base
        old = MultibodyPlant(1e-3)
        (instance,) = make_parser(old).AddModels(url=f"package://drake_prioctl/{name}.sdf")
        old.WeldFrames(old.world_frame(), old.GetFrameByName(base, instance))
        old.Finalize()
        new = make_model_plant(robot=name)
        a, b = old.CreateDefaultContext(), new.CreateDefaultContext()
        old.SetPositions(a, PAPER_Q)
        new.SetPositions(b, PAPER_Q)
        np.testing.assert_array_equal(old.CalcMassMatrix(a), new.CalcMassMatrix(b))
        np.testing.assert_array_equal(old.GetEffortUpperLimits(), new.GetEffortUpperLimits())
        assert old.num_frames() == new.num_frames()


def test_locked_mimic_fingers_are_welded_at_their_values(tmp_path):
    """Two prismatic fingers, one mimicking the other, locked: the plant has only the arm's
    positions, and each finger sits at its locked value."""
    fingers = (
        _link("left", "0.1")
        + _link("right", "0.1")
        + _joint("f1", "l3", "left", "0 1 0", "prismatic").replace('lower="-2.5"', 'lower="0"')
        + _joint("f2", "l3", "right", "0 -1 0", "prismatic")
        .replace('lower="-2.5"', 'lower="0"')
        .replace("</joint>", '<mimic joint="f1"/></joint>')
    )
    (tmp_path / "toy.urdf").write_text(ARM.replace("</robot>", fingers + "</robot>"))
    (tmp_path / "toy.yaml").write_text(DESCRIPTION + "locked: {f1: 0.02, f2: 0.02}\n")
    plant = make_model_plant(robot=str(tmp_path / "toy.yaml"))
    assert plant.num_positions() == 3 and plant.num_actuators() == 3
    context = plant.CreateDefaultContext()
    left = plant.GetBodyByName("left").EvalPoseInWorld(context).translation()
    right = plant.GetBodyByName("right").EvalPoseInWorld(context).translation()
    np.testing.assert_allclose(left - right, [0, 0.04, 0], atol=1e-12)


def test_the_tool_sensor_reads_its_own_weld_on_an_arm_with_locked_joints(tmp_path):
    """Locking a joint removes it from the plant, so joint indices skip it; the F/T sensor
    reads the reaction at its own weld (the reactions are listed by ordinal): at rest with
    nothing touching, the tool's contact force is zero, not the weight another weld carries."""
    from pydrake.systems.analysis import Simulator

    from drake_prioctl.builder import build_scenario
    from drake_prioctl.scenarios import load_scenario

    fingers = _link("left", "0.5") + _joint("f1", "l3", "left", "0 1 0", "prismatic")
    _write(
        tmp_path,
        arm=ARM.replace("</robot>", fingers + "</robot>"),
        description=DESCRIPTION + "locked: {f1: 0.0}\n",
    )
    scenario = load_scenario(str(tmp_path / "probe.yaml"))
    scenario.tool.enabled, scenario.pushes = True, []
    built = build_scenario(scenario)
    simulator = Simulator(built.diagram)
    simulator.AdvanceTo(0.3)  # settled: the first ticks' torque rate limit lets the arm sag
    sensor = built.systems["ft_sensor"]
    wrench = sensor.raw_wrench(sensor.GetMyContextFromRoot(simulator.get_context()))
    assert np.linalg.norm(wrench[3:]) < 0.05  # [N]; the finger's weld carries 4.9 N


def test_actuators_follow_the_joints(tmp_path):
    """Transmissions listed out of joint order are reordered (the actuation input is in
    actuator order, the controller's torque in joint order); `actuators: add` gives a file
    without any one per joint at the file's effort limit, or at effort_limits."""
    reordered = ARM.replace(_transmission("j1", "mj1"), "").replace(
        "</robot>", _transmission("j1", "mj1") + "</robot>"
    )
    plant = MultibodyPlant(1e-3)
    (tmp_path / "toy.urdf").write_text(reordered)
    (tmp_path / "toy.yaml").write_text(DESCRIPTION)
    add_robot(plant, str(tmp_path / "toy.yaml"))
    plant.Finalize()
    names = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices()]
    assert names == ["j1", "j2", "j3"]
    (tmp_path / "bare.urdf").write_text(ARM.split("<transmission")[0] + "</robot>\n")
    (tmp_path / "add.yaml").write_text(
        DESCRIPTION.replace("toy.urdf", "bare.urdf")
        + "actuators: add\neffort_limits: [40.0, 30.0, 20.0]\n"
    )
    plant = make_model_plant(robot=str(tmp_path / "add.yaml"))
    assert list(plant.GetEffortUpperLimits()) == [40.0, 30.0, 20.0]


def test_stl_collision_meshes_are_converted_into_a_cache(tmp_path, monkeypatch):
    """An STL mesh (Drake's parser with a SceneGraph takes only OBJ for a collision mesh,
    Meshcat draws no STL) is converted to OBJ once, into $DRAKE_PRIOCTL_CACHE, and the
    simulated plant gets it for both roles; `collision: none` leaves the robot without
    collision geometry."""
    pytest.importorskip("trimesh")
    monkeypatch.setenv("DRAKE_PRIOCTL_CACHE", str(tmp_path / "cache"))
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "box.stl").write_text(
        "solid t\n"
        + "".join(
            f"facet normal 0 0 0\nouter loop\nvertex {a}\nvertex {b}\nvertex {c}\nendloop\n"
            "endfacet\n"
            for a, b, c in (
                ("0 0 0", "0.1 0 0", "0 0.1 0"),
                ("0 0 0", "0 0 0.1", "0.1 0 0"),
                ("0 0 0", "0 0.1 0", "0 0 0.1"),
                ("0.1 0 0", "0 0 0.1", "0 0.1 0"),
            )
        )
        + "endsolid t\n"
    )
    mesh = (
        '<visual><geometry><mesh filename="../meshes/box.stl"/></geometry></visual>'
        '<collision><geometry><mesh filename="../meshes/box.stl"/></geometry></collision>'
    )
    arm = ARM.replace('<link name="tip"/>', f'<link name="tip">{mesh}</link>')
    (tmp_path / "urdf").mkdir()
    (tmp_path / "urdf" / "toy.urdf").write_text(arm)
    (tmp_path / "toy.yaml").write_text(DESCRIPTION.replace("toy.urdf", "urdf/toy.urdf"))
    for collision, count in (("mesh", 5), ("none", 0)):
        (tmp_path / f"{collision}.yaml").write_text(
            DESCRIPTION.replace("toy.urdf", "urdf/toy.urdf") + f"collision: {collision}\n"
        )
        plant, scene_graph = AddMultibodyPlant(
            MultibodyPlantConfig(time_step=1e-3), DiagramBuilder()
        )
        add_robot(plant, str(tmp_path / f"{collision}.yaml"))
        plant.Finalize()
        assert plant.num_collision_geometries() == count
        (visual,) = plant.GetVisualGeometriesForBody(plant.GetBodyByName("tip"))
        assert scene_graph.model_inspector().GetShape(visual).extension() == ".obj"
    (converted,) = (tmp_path / "cache" / "meshes").glob("*/box.obj")
    assert to_obj(tmp_path / "meshes" / "box.stl") == converted


def test_robot_errors_on_a_urdf_arm(tmp_path):
    """robot_errors' link errors are written into a URDF's inertials as into an SDF's: the
    simulated link is twice as heavy, the controller's model keeps the file's mass; the rotor
    inertia errors reach every controlled joint's actuator, also when a locked joint's
    actuator was taken out before them."""
    finger = _link("left", "0.1") + _joint("f1", "base", "left", "0 1 0", "prismatic")
    arm = ARM.replace("</robot>", finger + _transmission("f1", "mf1") + "</robot>")
    arm = arm.replace(_transmission("j1", "mj1"), "").replace(
        "</robot>", _transmission("j1", "mj1") + "</robot>"
    )  # the finger's actuator before j1's: the rebuilt actuators follow removed ones
    _write(tmp_path, arm=arm, description=DESCRIPTION + "locked: {f1: 0.0}\n")
    robot = str(tmp_path / "toy.yaml")
    plant = MultibodyPlant(1e-3)
    errors = RobotErrorsConfig(
        links=[LinkErrorConfig(link="l2", mass_scale=2.0)], rotor_inertia_scale=[2.0]
    )
    add_true_robot(plant, robot, errors)
    plant.Finalize()
    assert plant.GetBodyByName("l2").default_mass() == 2.0
    assert plant.num_actuators() == 3
    assert make_model_plant(robot=robot).GetBodyByName("l2").default_mass() == 1.0


def test_describe_gives_what_a_description_needs(tmp_path, capsys):
    """`robot describe` lists the joints with their limits, the links with their masses, the
    frames, the reach and the home; for a bare file, a description to start from."""
    _write(tmp_path)
    assert main(["robot", "describe", str(tmp_path / "toy.yaml")]) == 0
    out = capsys.readouterr().out
    for piece in ("j1", "revolute", "[ -143.2,   143.2] deg", "50.0 Nm", "l2 1", "wrist (on l3"):
        assert piece in out, out
    assert "reach: 0.400 m" in out and "total 4.00 kg" in out
    assert main(["robot", "describe", str(tmp_path / "toy.urdf")]) == 0
    assert "joints: [j1, j2, j3]" in capsys.readouterr().out


# -- Every error: one line, field, value, expected; nothing simulated --------------------------


def test_unknown_robot_name(tmp_path, capsys):
    """A robot name that is no shipped description lists those that are."""
    _refused(
        tmp_path,
        capsys,
        "robot: got 'toy2'",
        "lwr4plus",
        scenario=SCENARIO.replace("robot: toy.yaml", "robot: toy2"),
    )


def test_missing_files(tmp_path, capsys):
    """A robot file or a model file that does not exist."""
    _refused(
        tmp_path,
        capsys,
        "robot: got 'nope.yaml'",
        "an existing file",
        scenario=SCENARIO.replace("toy.yaml", "nope.yaml"),
    )
    _refused(
        tmp_path,
        capsys,
        "model: got 'arm.urdf'",
        "an existing file",
        description=DESCRIPTION.replace("toy.urdf", "arm.urdf"),
    )


def test_unmapped_package(tmp_path, capsys):
    """A package:// mesh URI whose package is neither listed nor a folder above the model."""
    mesh = '<visual><geometry><mesh filename="package://toy_meshes/l1.obj"/></geometry></visual>'
    arm = ARM.replace('<link name="tip"/>', f'<link name="tip">{mesh}</link>')
    _refused(
        tmp_path, capsys, "packages.toy_meshes", "a folder for the package 'toy_meshes'", arm=arm
    )
    _refused(
        tmp_path,
        capsys,
        "packages.meshes: got 'pip:no-such-dist/share'",
        "an installed Python distribution 'no-such-dist'",
        description=DESCRIPTION + "packages: {meshes: 'pip:no-such-dist/share'}\n",
    )


def test_floating_base(tmp_path, capsys):
    """A description without a base on a file that welds none; a second free tree."""
    _refused(
        tmp_path,
        capsys,
        "base: got ''",
        "(a floating base)",
        description=DESCRIPTION.replace("base: base\n", ""),
    )
    _refused(
        tmp_path,
        capsys,
        "base: got 'base'",
        "['loose'] would float",
        arm=ARM.replace('<link name="tip"/>', '<link name="tip"/>' + _link("loose")),
    )


def test_joint_kinds(tmp_path, capsys):
    """A controlled joint that is neither revolute nor prismatic, and one that is fixed."""
    arm = ARM.replace('<joint name="j3" type="revolute">', '<joint name="j3" type="planar">')
    arm = arm.replace(_transmission("j3", "mj3"), "")  # Drake actuates 1-DoF joints only
    _refused(
        tmp_path,
        capsys,
        "joints[2]: got 'j3 (planar)'",
        "a revolute or prismatic joint",
        arm=arm,
    )
    _refused(
        tmp_path,
        capsys,
        "joints[2]: got 'flange_joint'",
        "a revolute or prismatic",
        description=DESCRIPTION.replace("j3]", "flange_joint]"),
    )


def test_joints_locked_and_ordered(tmp_path, capsys):
    """A moving joint neither controlled nor locked; joints out of the model's order; a joint
    the model does not have; a controlled joint that mimics another."""
    _refused(
        tmp_path,
        capsys,
        "locked: got {}",
        "a value for each moving joint not in joints: ['j3']",
        description=DESCRIPTION.replace(", j3]", "]").replace("0.8, 0.8]", "0.8]"),
    )
    _refused(
        tmp_path,
        capsys,
        "joints: got ['j2', 'j1', 'j3']",
        "the model's order",
        description=DESCRIPTION.replace("[j1, j2", "[j2, j1"),
    )
    _refused(
        tmp_path,
        capsys,
        "joints[2]: got 'j4'",
        "one of ['j1', 'j2', 'j3']",
        description=DESCRIPTION.replace("j3]", "j4]"),
    )
    mimic = ARM.replace('velocity="2"/></joint>', 'velocity="2"/><mimic joint="j2"/></joint>', 1)
    _refused(tmp_path, capsys, "joints[0]: got 'j1'", "it mimics 'j2'", arm=mimic)


def test_actuators(tmp_path, capsys):
    """A model with no actuators; duplicate actuator names; added actuators without limits."""
    bare = ARM.split("<transmission")[0] + "</robot>\n"
    _refused(tmp_path, capsys, "actuators: got 'file'", "none", "actuators: add", arm=bare)
    duplicate = ARM.replace('actuator name="mj2"', 'actuator name="mj1"')
    _refused(tmp_path, capsys, "actuator name: got 'mj1'", "named once", arm=duplicate)
    no_effort = bare.replace('effort="50" ', "")
    _refused(
        tmp_path,
        capsys,
        "effort_limits: got []",
        "joint 'j1' has none",
        arm=no_effort,
        description=DESCRIPTION + "actuators: add\n",
    )


def test_inertias(tmp_path, capsys):
    """A negative mass, an impossible rotational inertia, and an end link with no mass at all
    (the mass matrix is singular)."""
    _refused(
        tmp_path,
        capsys,
        "link 'l2' mass: got -1.0",
        "a finite mass >= 0",
        arm=ARM.replace(_link("l2"), _link("l2", "-1.0")),
    )
    impossible = _link("l2", "1.0", 'ixx="0.01" iyy="0.01" izz="0.05"')
    _refused(
        tmp_path,
        capsys,
        "link 'l2' inertia",
        "a rigid body can",
        arm=ARM.replace(_link("l2"), impossible),
    )
    massless = '<link name="l3"/>'
    _refused(
        tmp_path,
        capsys,
        "link 'l3' inertia",
        "the mass matrix is singular",
        arm=ARM.replace(_link("l3"), massless),
    )


def test_frames_and_links_that_do_not_exist(tmp_path, capsys):
    """The base, the flange and a task frame's link must exist; the error lists those that do."""
    _refused(
        tmp_path,
        capsys,
        "base: got 'bse'",
        "one of ['base', 'l1'",
        description=DESCRIPTION.replace("base: base", "base: bse"),
    )
    _refused(
        tmp_path,
        capsys,
        "flange: got 'tpi'",
        "'tip'",
        description=DESCRIPTION.replace("flange: tip", "flange: tpi"),
    )
    _refused(
        tmp_path,
        capsys,
        "frames.wrist.link: got 'l4'",
        "'l3'",
        description=DESCRIPTION.replace("link: l3", "link: l4"),
    )


def test_fields_of_the_description(tmp_path, capsys):
    """A misspelt key (with the file and line), a home of the wrong length and one beyond the
    joint limits, a locked value beyond its joint's limits."""
    _refused(
        tmp_path,
        capsys,
        "toy.yaml:5: flnage",
        "did you mean 'flange'",
        description=DESCRIPTION.replace("flange: tip", "flnage: tip"),
    )
    _refused(
        tmp_path,
        capsys,
        "home: got [0.0, 0.8]",
        "3 numbers",
        description=DESCRIPTION.replace("0.8, 0.8]", "0.8]"),
    )
    _refused(
        tmp_path,
        capsys,
        "home[2]: got -3.0",
        "within joint 'j3'",
        description=DESCRIPTION.replace("0.8, 0.8]", "0.8, -3.0]"),
    )


def test_fewer_joints_than_the_tasks_need(tmp_path, capsys):
    """Flange XYZ and wrist XY (5 rows) on a 3-joint arm."""
    tasks = SCENARIO.replace("axes: xy", "axes: xyz").replace(
        "nullspace:",
        "  - tasks:\n      - {name: w, kind: position, frame: wrist, axes: xy, kp: [400.0], "
        "kd: [40.0]}\nnullspace:",
    )
    _refused(
        tmp_path,
        capsys,
        "levels: got 'task dimensions [3, 2] (total 5)'",
        "at most 2 in total on a 3-joint robot",
        scenario=tasks,
    )


def test_a_push_on_a_link_the_arm_lacks(tmp_path, capsys):
    """Pushes and task frames name the description's links: a wrong one lists those there are."""
    _refused(
        tmp_path,
        capsys,
        "pushes[0].body: got 'l5'",
        "'l3'",
        scenario=SCENARIO.replace("body: l2", "body: l5"),
    )


def test_the_errors_are_config_errors(tmp_path):
    """get_robot raises them as ConfigError with the field, for code that calls it."""
    _write(tmp_path, description=DESCRIPTION.replace("flange: tip", "flange: tpi"))
    with pytest.raises(ConfigError) as info:
        get_robot(str(tmp_path / "toy.yaml"))
    assert info.value.field == "flange" and info.value.value == "tpi"
