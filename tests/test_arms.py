"""Real third-party arms as users have them: the Franka Panda, the UR5 and the xArm7 of
example-robot-data (URDFs with package:// meshes, STL/DAE, a mimic finger pair, a URDF that
welds itself to the world), run with the paper's Case III tasks.

They need the `[arms]` extra (example-robot-data, trimesh), which `make test` installs; without
it these tests skip.
"""

import importlib.metadata
import importlib.util

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.cli import main
from drake_prioctl.models import get_robot, make_model_plant
from drake_prioctl.overrides import for_robot
from drake_prioctl.run import simulate
from drake_prioctl.scenarios import load_scenario, resolved
from drake_prioctl.world.station import add_scenario_scene


def _has_arms() -> bool:
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return False
    return importlib.util.find_spec("trimesh") is not None


pytestmark = pytest.mark.skipif(not _has_arms(), reason="needs pip install -e '.[arms]'")

#: name → (joints, effort limits of the file [Nm], flange at home [m]).
ARMS = {
    "panda": (7, [87.0] * 4 + [12.0] * 3, [0.3069, 0.0, 0.5903]),
    "ur5": (6, [150.0] * 3 + [28.0] * 3, [0.4869, 0.1092, 0.4319]),
    "xarm7": (7, [50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 20.0], [0.5428, 0.0, 0.3146]),
}


@pytest.mark.parametrize("name", sorted(ARMS))
def test_arm_loads_as_its_file_has_it(name):
    """Each arm's controller model: its joints and actuators in order, at the file's effort
    limits; at home the flange points straight down in front of the robot; the mass matrix is
    positive definite."""
    n, effort, flange = ARMS[name]
    robot = get_robot(name)
    plant = make_model_plant(robot=name)
    assert plant.num_positions() == n == len(robot.joints) and plant.num_actuators() == n
    np.testing.assert_array_equal(plant.GetEffortUpperLimits(), effort)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot.home)
    X = plant.GetFrameByName("flange").CalcPoseInWorld(context)
    np.testing.assert_allclose(X.translation(), flange, atol=1e-4)
    np.testing.assert_allclose(X.rotation().matrix()[:, 2], [0, 0, -1], atol=1e-4)
    assert np.linalg.eigvalsh(plant.CalcMassMatrix(context)).min() > 0


def test_panda_fingers_are_locked_and_its_meshes_converted(tmp_path, monkeypatch):
    """The Panda's mimic finger pair is welded at 2 cm each; its STL collision meshes become OBJ
    in the cache, so the simulated plant (with a SceneGraph) has every link's collision
    geometry; its DAE visuals are drawn as they are."""
    monkeypatch.setenv("DRAKE_PRIOCTL_CACHE", str(tmp_path))
    s = resolved(load_scenario("panda_case3"))
    plant, scene_graph = add_scenario_scene(DiagramBuilder(), s)
    assert plant.num_positions() == 7
    converted = sorted(p.name for p in tmp_path.glob("meshes/*/*.obj"))
    assert converted == sorted([f"link{i}.obj" for i in range(8)] + ["hand.obj"])
    for link in ("panda_link1", "panda_link5", "panda_hand"):
        assert plant.GetCollisionGeometriesForBody(plant.GetBodyByName(link))
    context = plant.CreateDefaultContext()
    left = plant.GetBodyByName("panda_leftfinger").EvalPoseInWorld(context)
    right = plant.GetBodyByName("panda_rightfinger").EvalPoseInWorld(context)
    assert np.linalg.norm(left.translation() - right.translation()) == pytest.approx(0.04)
    assert len(scene_graph.model_inspector().GetCollisionCandidates()) > 0  # the table's


def test_describe_a_real_arm(capsys):
    """`robot describe panda`: the joints with the URDF's limits, the locked fingers, the frames
    the description adds."""
    assert main(["robot", "describe", "panda"]) == 0
    out = capsys.readouterr().out
    for piece in (
        "panda_joint4              revolute   [ -176.0,    -4.0] deg",
        "locked: panda_finger_joint1 = 0.02",
        "flange (on panda_link8",
        "wrist (on panda_link7",
        "reach: 0.986 m",
    ):
        assert piece in out, out


@pytest.mark.slow
def test_panda_case3_observer_holds_level_1_and_the_null_space_yields(tmp_path):
    """compare panda_case3: level 1 (flange XYZ) peaks at most 0.5 mm during the pushes with
    the observer and at least 10 times more without; the null space yields to push A and comes
    back after it, as on the LWR."""
    scenario = load_scenario("panda_case3")
    on, _ = simulate(scenario, compensate=True, figures=False, replay=False)
    # Without the observer level 1 leaves its 10 mm bound in push B (4.5-6 s): run through it.
    off, _ = simulate(scenario, compensate=False, duration=6.5, figures=False, replay=False)
    level_1 = on["tasks"][0]["peak_error_during_pushes"]
    assert level_1 <= 0.5e-3
    assert off["tasks"][0]["peak_error_during_pushes"] >= 10 * level_1
    push_a = on["nullspace"]["per_push"][0]
    assert push_a["peak_yield_rad"] > 0.02 and push_a["yield_after_rad"] < 1e-3
    assert on["safety"]["fallback_s"] == 0.0


@pytest.mark.slow
def test_ur5_holds_its_tasks_with_a_one_dof_null_space():
    """ur5_hold: 6 joints, 3 + 2 task rows; both levels hold within 0.5 mm while pushed, the
    spin about the tool axis yields to the hand on the wrist and comes back."""
    on, _ = simulate(load_scenario("ur5_hold"), figures=False, replay=False)
    assert [t["peak_error_during_pushes"] < 0.5e-3 for t in on["tasks"]] == [True, True]
    spin = on["nullspace"]["per_push"][3]
    assert spin["peak_yield_rad"] > 0.005 and on["nullspace"]["largest_yield_after"] < 1e-3
    assert on["safety"]["fallback_s"] == 0.0


@pytest.mark.slow
def test_xarm7_runs_case3s_tasks():
    """panda_case3 --robot xarm7 (the first two pushes): the tasks hold within 2 mm, nothing
    falls back, and the null space comes back after push A."""
    scenario = for_robot(load_scenario("panda_case3"), "xarm7")
    on, _ = simulate(scenario, duration=7.0, figures=False, replay=False)
    assert max(t["peak_error_during_pushes"] for t in on["tasks"]) < 2e-3
    assert on["safety"]["fallback_s"] == 0.0
    assert on["nullspace"]["per_push"][0]["yield_after_rad"] < 1e-3
