"""`drake-prioctl robot describe`: what a description or a model file gives the controller — the
joints with their limits, the links and their masses, the frames, the reach, the home — enough
to write a description and a scenario."""

import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JointIndex

from drake_prioctl.robots.loader import RobotModel, actuators_of
from drake_prioctl.robots.resolve import add_robot, get_robot


def _limits(low: float, high: float, revolute: bool) -> str:
    if revolute:
        return f"[{math.degrees(low):7.1f}, {math.degrees(high):7.1f}] deg"
    return f"[{low:7.4f}, {high:7.4f}] m  "


def _reach(plant, context, robot: RobotModel) -> float:
    """The link lengths from joint 2's origin to the flange (an upper bound of the distance
    between them over every configuration; equal to it when the arm can stretch)."""
    joints = [plant.GetJointByName(j) for j in robot.joints]
    points = [j.frame_on_child().CalcPoseInWorld(context).translation() for j in joints[1:]]
    points.append(plant.GetFrameByName(robot.flange_frame).CalcPoseInWorld(context).translation())
    return float(sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:], strict=False)))


def describe(name_or_path: str) -> str:
    """The text `robot describe` prints for `name_or_path` (any `robot:` value)."""
    robot = get_robot(name_or_path)
    d = robot.description
    plant = MultibodyPlant(1e-3)
    instance = add_robot(plant, robot)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot.home)
    lines = [f"{robot.name}: {robot.source}"]
    lines.append(f"  model: {robot.model_path} ({robot.format})")
    for package, folder in robot.packages:
        if package != "drake_prioctl" or "drake_prioctl" in robot.url:
            lines.append(f"  package {package}: {folder}")
    how = "the file welds it" if robot.welded_by_file else "welded by the description"
    lines.append(f"  base: {robot.base_link} ({how})")
    actuators = {a.joint().name(): a for a in actuators_of(plant, instance)}
    lines.append(f"  joints ({len(robot.joints)} controlled, in order):")
    lines.append(
        "    #  name                      kind       limits                 velocity     "
        "effort   damping  rotor·G²"
    )
    for k, name in enumerate(robot.joints):
        joint = plant.GetJointByName(name, instance)
        revolute = joint.type_name() == "revolute"
        low, high = joint.position_lower_limits()[0], joint.position_upper_limits()[0]
        actuator = actuators[name]
        reflected = actuator.default_rotor_inertia() * actuator.default_gear_ratio() ** 2
        unit = ("rad/s", "Nm") if revolute else ("m/s", "N")
        lines.append(
            f"    {k + 1:<2} {name:<25} {joint.type_name():<10} "
            f"{_limits(low, high, revolute)}"
            f" {joint.velocity_upper_limits()[0]:6.3f} {unit[0]:<5} "
            f"{actuator.effort_limit():6.1f} {unit[1]:<2} {joint.default_damping():7.3f}  "
            f"{reflected:.3g}"
        )
    for name, value in d.locked.items():
        lines.append(f"  locked: {name} = {value:g}")
    masses = []
    total = 0.0
    for index in plant.GetBodyIndices(instance):
        body = plant.get_body(index)
        total += body.default_mass()
        masses.append(f"{body.name()} {body.default_mass():.3g}")
    lines.append(f"  links (kg): {', '.join(masses)}; total {total:.2f} kg")
    # The frames one names in a scenario: the file's own and the description's, not the
    # joint frames the parser makes.
    joints = [
        plant.get_joint(JointIndex(i))
        for i in range(plant.num_joints())
        if plant.has_joint(JointIndex(i))
        and plant.get_joint(JointIndex(i)).model_instance() == instance
    ]
    joint_frames = {f.name() for j in joints for f in (j.frame_on_parent(), j.frame_on_child())}
    frames = []
    for index in plant.GetFrameIndices(instance):
        frame = plant.get_frame(index)
        name = frame.name()
        if (
            name in ("", "__model__")
            or name == frame.body().name()
            or name in joint_frames
            or any(name.startswith(f"{j.name()}_") for j in joints)
        ):
            continue
        p = frame.GetFixedPoseInBodyFrame().translation()
        frames.append(f"{frame.name()} (on {frame.body().name()} at {np.round(p, 4).tolist()})")
    lines.append(f"  frames: {', '.join(frames) if frames else 'none but the links'}")
    X = plant.GetFrameByName(robot.flange_frame, instance).CalcPoseInWorld(context)
    home = ", ".join(f"{q:.4f}" for q in robot.home)
    lines.append(
        f"  home: [{home}]: flange at {np.round(X.translation(), 4).tolist()} m, its z axis "
        f"{np.round(X.rotation().matrix()[:, 2], 3).tolist()}"
    )
    lines.append(
        f"  reach: {_reach(plant, context, robot):.3f} m of links from joint 2 to the flange"
    )
    M = plant.CalcMassMatrix(context)
    eig = np.linalg.eigvalsh(M)
    lines.append(
        f"  mass matrix at home: diagonal {np.round(np.diag(M), 4).tolist()} kg m², "
        f"eigenvalues {eig[0]:.3g} … {eig[-1]:.3g}"
    )
    welds = sorted(j.name() for j in joints if j.type_name() == "weld")
    lines.append(f"  fixed joints: {', '.join(welds) if welds else 'none'}")
    if robot.source == str(robot.model_path):  # a bare model file: a description to start from
        lines.append("  a description to start from (my_robot.yaml; see docs/models.md):")
        lines.append(f"    model: {robot.model_path}")
        lines.append(f"    base: {robot.base_link}")
        lines.append(f"    joints: [{', '.join(robot.joints)}]")
        lines.append(f"    flange: {d.flange or robot.flange_frame}")
        lines.append("    frames: {wrist: {link: LINK, xyz: [0.0, 0.0, 0.0]}}")
        lines.append(f"    home: [{home}]")
    return "\n".join(lines)


__all__ = ["describe"]
