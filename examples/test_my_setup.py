"""My arm, my tasks and a 20 N push on the forearm: the tool holds within 0.1 mm, priority
holds and no torque leaves its limits. Run it with `pytest examples/test_my_setup.py`."""

from drake_prioctl.scenario_world import PushConfig
from drake_prioctl.testing import assert_priority, assert_tasks_hold, assert_within_limits

KP, KD = 900.0, 60.0  # the tool task's gains
PUSH = PushConfig(body="lwr_4_link", point=[0, 0, 0.1], force=[0, 20, 0], start=0.3, end=1.0)


def test_tool_holds_while_the_forearm_is_pushed(prioctl_scenario, prioctl_run):
    gains = [f"levels[0].tasks[0].kp=[{KP}]", f"levels[0].tasks[0].kd=[{KD}]"]
    scenario = prioctl_scenario("case3", "pushes=[]", *gains)  # my own pushes only
    result = prioctl_run(scenario, 1.5, pushes=[PUSH])
    assert_tasks_hold(result, 1e-4, during="pushes")  # 0.1 mm
    assert_priority(result, tolerance=1e-9)
    assert_within_limits(result)
