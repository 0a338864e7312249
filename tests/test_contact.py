"""The contact estimator: surfaces, the constrained fit, isolation, the system, its config."""

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Cylinder, Sphere
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from drake_prioctl.controller.contact import (
    SIZE,
    ContactEstimator,
    contact_jacobians_T,
    fit_forces,
    isolate,
    link_surfaces,
    sample_shape,
)
from drake_prioctl.errors import ConfigError
from drake_prioctl.models import PAPER_Q, make_model_plant
from drake_prioctl.scenarios import ContactEstimationConfig, load_scenario, resolved


@pytest.fixture(scope="module")
def plant():
    return make_model_plant(robot="lwr4plus")


@pytest.fixture(scope="module")
def estimator(plant):
    return ContactEstimator(
        plant=plant,
        robot="lwr4plus",
        config=ContactEstimationConfig(enabled=True),
    )


@pytest.mark.parametrize(
    "shape, distance",
    [
        (Sphere(0.06), lambda p: np.linalg.norm(p, axis=1) - 0.06),
        (
            Capsule(0.05, 0.2),
            lambda p: (
                np.linalg.norm(p - np.c_[0 * p[:, :2], np.clip(p[:, 2], -0.1, 0.1)], axis=1) - 0.05
            ),
        ),
        (
            Cylinder(0.04, 0.03),
            lambda p: np.maximum(np.hypot(p[:, 0], p[:, 1]) - 0.04, np.abs(p[:, 2]) - 0.015),
        ),
        (Box(0.1, 0.2, 0.3), lambda p: np.max(np.abs(p) - [0.05, 0.1, 0.15], axis=1)),
    ],
)
def test_samples_lie_on_the_surface_with_outward_normals(shape, distance):
    """Every sample is on the shape's surface (signed distance 0), its normal is a unit vector
    pointing out (a step along it leaves the shape, a step against it enters), and the
    samples cover the surface about `spacing` apart."""
    p, n = sample_shape(shape, 0.01)
    assert np.max(np.abs(distance(p))) < 1e-9
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.all(distance(p + 1e-3 * n) > 0) and np.all(distance(p - 1e-3 * n) < 0)
    # nearest-neighbour distance about the spacing
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p))
    assert 0.004 < np.median(d.min(axis=1)) < 0.014


def test_the_lwr_links_are_sampled_from_their_collision_shapes():
    """All seven links get candidates, from their capsules, sphere and cylinder."""
    surfaces = link_surfaces("lwr4plus", 0.01)
    assert [s.name for s in surfaces] == [f"lwr_{i}_link" for i in range(1, 8)]
    assert all(len(s.points_B) > 100 for s in surfaces)


def test_isolation_is_the_last_significant_joint():
    """The last joint above its threshold, 1-based; 0 when none is."""
    assert isolate(np.array([1.0, -2.0, 0.3, 0.01, 0.0, 0.0, 0.0]), 0.05) == 3
    assert isolate(np.zeros(7), 0.05) == 0


def test_contact_jacobian_matches_drake(plant):
    """Jcᵀ from the body origin's Jacobians equals Drake's translational Jacobian at the point."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, np.random.default_rng(0).uniform(-1, 1, 7))
    body = plant.GetBodyByName("lwr_5_link")
    world = plant.world_frame()
    p_B = np.array([0.03, -0.05, 0.1])
    J = plant.CalcJacobianSpatialVelocity(
        ctx, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3), world, world
    )
    R = body.EvalPoseInWorld(ctx).rotation().matrix()
    A = contact_jacobians_T(J[3:], J[:3], (R @ p_B)[None])[0]
    Jv = plant.CalcJacobianTranslationalVelocity(
        ctx, JacobianWrtVariable.kV, body.body_frame(), p_B, world, world
    )
    assert np.allclose(A, Jv.T, atol=1e-12)


def test_the_fit_recovers_a_force_in_the_cone_and_stays_in_it():
    """An exact r = Aᵀf with f inside the friction cone gives f back with no residual; an f
    outside it gives a force inside the cone that no sampled cone force beats (the QP)."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(2, 7, 3))
    inward = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    f_in = np.array([0.1, -0.2, 1.0])  # tangential 0.22 < 0.5
    f, cost = fit_forces(A[0] @ f_in, A[:1], inward[:1], 0.5)
    assert np.allclose(f[0], f_in, atol=1e-6) and cost[0] < 1e-6
    r = A[1] @ np.array([1.0, 0.0, 0.2])  # far outside the cone
    f, cost = fit_forces(r, A[1:], inward[1:], 0.5)
    assert np.hypot(f[0, 0], f[0, 1]) <= 0.5 * f[0, 2] + 1e-9 and f[0, 2] >= 0
    for _ in range(2000):
        a = rng.uniform(0, 0.5)
        phi = rng.uniform(0, 2 * np.pi)
        g = rng.uniform(0, 3) * np.array([a * np.cos(phi), a * np.sin(phi), 1.0])
        assert np.linalg.norm(r - A[1] @ g) >= cost[0] - 2e-2 * np.linalg.norm(r)


def _push(plant, ctx, link, index, rng, cone=0.7):
    """r of a push at sample `index` of a dense surface of `link` (1-based), its world point
    and force: 10–40 N within `cone` [rad] of the inward normal (40°: inside the estimator's
    μ = 1 cone)."""
    s = link_surfaces("lwr4plus", 0.004)[link - 1]
    body = plant.GetBodyByName(s.name)
    X = body.EvalPoseInWorld(ctx)
    inward = -(X.rotation().matrix() @ s.normals_B[index])
    a = rng.normal(size=3)
    a -= (a @ inward) * inward
    a /= np.linalg.norm(a)
    th = np.arccos(rng.uniform(np.cos(cone), 1.0))  # uniform over the cone
    F = rng.uniform(10, 40) * (np.cos(th) * inward + np.sin(th) * a)
    world = plant.world_frame()
    Jv = plant.CalcJacobianTranslationalVelocity(
        ctx, JacobianWrtVariable.kV, body.body_frame(), s.points_B[index], world, world
    )
    return Jv.T @ F, X @ s.points_B[index], F


@pytest.mark.parametrize("link", [5, 6, 7])
def test_a_push_on_the_forearm_or_wrist_is_found(plant, estimator, link):
    """On links 5–7 (r has 5–7 components) the link is right, the point within 3 cm and the
    force within 10 % for most of 12 random surface pushes at q_d."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    rng = np.random.default_rng(link)
    n = len(link_surfaces("lwr4plus", 0.004)[link - 1].points_B)
    hits = 0
    for _ in range(12):
        r, p, F = _push(plant, ctx, link, rng.integers(n), rng)
        e = estimator.estimate(r, np.array(PAPER_Q))
        err = np.linalg.norm(e.point_W - p)
        hits += (
            e.link == link
            and err < 0.03
            and np.linalg.norm(e.force_W - F) < 0.1 * np.linalg.norm(F)
        )
    assert hits >= 10


def test_a_push_on_the_upper_arm_is_ambiguous_and_the_set_holds_it(plant, estimator):
    """On link 3 (3 components for 5 unknowns) the estimate reports many candidates, and the
    true point is within 2 cm of one of them in most pushes."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    rng = np.random.default_rng(33)
    n = len(link_surfaces("lwr4plus", 0.004)[2].points_B)
    held = 0
    for _ in range(12):
        r, p, _ = _push(plant, ctx, 3, rng.integers(n), rng)
        e = estimator.estimate(r, np.array(PAPER_Q))
        assert e.spread_m > 0.02
        held += np.min(np.linalg.norm(e.candidates_W - p, axis=1)) < 0.02
    assert held >= 10


def test_the_system_detects_with_hysteresis(plant):
    """Above `threshold` a contact starts; between release × threshold and threshold it stays
    on; below it, it ends. The outputs carry the estimate and its candidates."""
    dut = ContactEstimator(plant=plant, robot="lwr4plus", config=ContactEstimationConfig())
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == [
        "contact_estimated",
        "contact_candidates_estimated",
    ]
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "external_torque_estimated",
        "position_measured",
    ]
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    r, _, _ = _push(plant, ctx, 6, 100, np.random.default_rng(0))
    r *= 2.0 / np.max(np.abs(r))  # ‖r‖∞ = 2 N m
    sim = Simulator(dut)
    context = sim.get_mutable_context()
    dut.GetInputPort("position_measured").FixValue(context, PAPER_Q)
    out = dut.GetOutputPort("contact_estimated")
    for scale, expected in ((0.0, 0.0), (1.0, 1.0), (0.4, 1.0), (0.2, 0.0), (0.4, 0.0)):
        dut.GetInputPort("external_torque_estimated").FixValue(context, scale * r)
        sim.AdvanceTo(context.get_time() + 0.02)
        value = out.Eval(context)
        assert value.shape == (SIZE,) and value[0] == expected, (scale, value)
    dut.GetInputPort("external_torque_estimated").FixValue(context, r)
    sim.AdvanceTo(context.get_time() + 0.02)
    value = out.Eval(context)
    e = dut.estimate(r, np.array(PAPER_Q))
    assert value[1] == e.link and np.allclose(value[2:5], e.point_W) and value[8] < 0.05
    cands = dut.GetOutputPort("contact_candidates_estimated").Eval(context)
    assert cands.shape[1] == 3 and np.allclose(cands[0], value[2:5])


@pytest.mark.parametrize(
    "field, value",
    [
        ("period", 0.0015),
        ("threshold", 0.0),
        ("release", 1.5),
        ("spacing", 0.5),
        ("friction", -1.0),
    ],
)
def test_bad_settings_are_refused_naming_the_field(field, value):
    """Each bad value of contact_estimation is refused with its field and value."""
    s = load_scenario("case3")
    setattr(s.contact_estimation, field, value)
    with pytest.raises(ConfigError, match=f"contact_estimation.{field}"):
        resolved(s)


def test_off_by_default_and_refused_on_a_baseline():
    """The estimator is off unless asked for, and a baseline (no observer) refuses it."""
    from drake_prioctl.builder import build_scenario

    s = load_scenario("case3")
    assert not s.contact_estimation.enabled
    s.contact_estimation.enabled = True
    s.controller = "osc"
    with pytest.raises(ConfigError, match="contact_estimation.enabled"):
        build_scenario(s)


def test_the_replay_draws_the_estimated_force_while_in_contact():
    """The estimate's arrow appears at the estimated point when a contact is reported and is
    hidden otherwise (it reads the vector by its layout, without importing the controller)."""
    from pydrake.geometry import Meshcat

    from drake_prioctl.world.visualization import ESTIMATE_PATH, EstimateArrow

    meshcat = Meshcat()
    dut = EstimateArrow(size=SIZE, meshcat=meshcat)
    context = dut.CreateDefaultContext()
    value = np.zeros(SIZE)
    dut.GetInputPort("contact_estimated").FixValue(context, value)
    dut.ForcedPublish(context)
    hidden = meshcat._GetPackedProperty(ESTIMATE_PATH, "visible")
    value[:8] = [1.0, 5.0, 0.1, 0.2, 0.3, 0.0, 20.0, 0.0]
    dut.GetInputPort("contact_estimated").FixValue(context, value)
    dut.ForcedPublish(context)
    shown = meshcat._GetPackedProperty(ESTIMATE_PATH, "visible")
    assert hidden != shown
    pose = meshcat._GetPackedTransform(ESTIMATE_PATH)
    assert len(pose) > 0 and meshcat.HasPath(f"{ESTIMATE_PATH}/shaft/cylinder")


def test_the_normal_equations_match_the_contact_jacobians():
    """G and b from the 6-D form equal AᵀA and Aᵀr of the candidates' Jcᵀ."""
    from drake_prioctl.controller.contact import normal_equations

    rng = np.random.default_rng(5)
    Jv, Jw, d, r = (
        rng.normal(size=(3, 7)),
        rng.normal(size=(3, 7)),
        rng.normal(size=(9, 3)),
        rng.normal(size=7),
    )
    A = contact_jacobians_T(Jv, Jw, d)
    G, b = normal_equations(r, Jv, Jw, d)
    assert np.allclose(G, np.swapaxes(A, 1, 2) @ A, atol=1e-12)
    assert np.allclose(b, np.einsum("nvi,v->ni", A, r), atol=1e-12)


def test_a_near_base_residual_gives_a_bounded_force(plant, estimator):
    """Case III's first push, on joint 3's axis, leaves r on joints 1–2 only; at its ramp's
    start (r on joint 1 alone, as logged at 1.09 s) a candidate whose force has almost no
    moment needed 10⁵ N: every fit stays within max_force (200 N) and finite."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    body = plant.GetBodyByName("lwr_3_link")
    world = plant.world_frame()
    Jv = plant.CalcJacobianTranslationalVelocity(
        ctx, JacobianWrtVariable.kV, body.body_frame(), [0.0, 0.0, 0.12], world, world
    )
    r = Jv.T @ np.array([10.0, 20.0, 0.0])  # at the point on joint 3's axis: r_3 = 0
    assert abs(r[1]) > 1.0 and np.allclose(r[2:], 0.0, atol=1e-9)
    e = estimator.estimate(r, np.array(PAPER_Q))
    assert e.link == 2
    assert np.all(np.isfinite(e.force_W)) and np.linalg.norm(e.force_W) <= 200.0 + 1e-9
    e = estimator.estimate(np.r_[-1.2, 2e-4, np.zeros(5)], np.array(PAPER_Q))  # the logged r
    assert e.link == 1
    assert np.all(np.isfinite(e.force_W)) and np.linalg.norm(e.force_W) <= 200.0 + 1e-9
    assert 0.0 <= e.fit_residual <= 1.0


def test_the_summary_by_link_counts_misses_and_reads_sweep_rows(tmp_path):
    """A campaign's rows (CSV text) give the rates by true link: a push never detected counts
    as not isolated, and the medians come from the found ones."""
    from drake_prioctl.sweep import contact_summary

    def row(link, true, err, ambiguous="False", held="True"):
        return {
            "status": "ok",
            "contact.link": link,
            "contact.true_link": true,
            "contact.point_error_m": err,
            "contact.force_error_rel": "0.1" if err else "",
            "contact.fit_residual": "0.01" if err else "",
            "contact.ambiguous": ambiguous if err else "",
            "contact.truth_in_candidates": held if err else "",
        }

    rows = [
        row("lwr_6_link", "lwr_6_link", "0.01"),
        row("lwr_6_link", "lwr_6_link", "0.03"),
        row("", "lwr_6_link", ""),
        row("lwr_3_link", "lwr_3_link", "0.2", "True", "False"),
    ]
    s = contact_summary(rows, tmp_path)
    assert s["lwr_6_link"]["pushes"] == 3
    assert s["lwr_6_link"]["isolation_rate"] == pytest.approx(2 / 3)
    assert s["lwr_6_link"]["point_error_m_median"] == pytest.approx(0.02)
    assert s["lwr_3_link"]["ambiguous_fraction"] == 1.0
    assert s["lwr_3_link"]["truth_in_candidates_rate"] == 0.0
    assert (tmp_path / "contact_by_link.json").is_file()


@pytest.mark.slow
def test_a_simulated_push_on_the_wrist_is_found(plant):
    """In a 0.6 s run of the campaign's scenario, a 25 N push on link 6's sphere, 35° off its
    normal, is one event on link 6, within 3 cm and 10 % of the truth, and metrics.json's
    summary says so."""
    from pathlib import Path

    from drake_prioctl.run import simulate

    s = load_scenario(str(Path(__file__).resolve().parent.parent / "sweeps/contact_case3.yaml"))
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, PAPER_Q)
    R = plant.GetBodyByName("lwr_6_link").EvalPoseInWorld(ctx).rotation().matrix()
    s.pushes[0].body = "lwr_6_link"
    # Not at the sphere's poles on joint 6's axis (link 6's y), where the moment about it is
    # zero for any force and the push isolates to link 5.
    s.pushes[0].point = [0.06, 0.0, 0.0]
    s.pushes[0].force = (25.0 * R @ [-np.cos(0.6), 0.0, np.sin(0.6)]).tolist()  # inward: -x
    metrics, _ = simulate(s, figures=False, replay=False)
    (event,) = metrics["contact_estimation"]["events"]
    assert event["link"] == event["true_link"] == "lwr_6_link"
    assert event["point_error_m"] < 0.03 and event["force_error_rel"] < 0.1
    assert metrics["contact_estimation"]["by_link"]["lwr_6_link"]["isolation_rate"] == 1.0


def test_bench_reports_the_estimator_cost():
    """`bench` has the estimator's CPU time per update by link and per 1 ms tick."""
    from drake_prioctl.bench import contact_estimator_cost, format_contact

    c = contact_estimator_cost(samples=2)
    assert set(c["update_us_by_link"]) == {f"lwr_{k}_link" for k in range(3, 8)}
    assert 0 < c["update_us_median"] <= c["update_us_p99"]
    assert c["per_tick_us"] == pytest.approx(c["update_us_median"] / 10, rel=0.01)
    assert "per 1 ms tick" in format_contact(c)
