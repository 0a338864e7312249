"""The compiled kernels against the numpy reference, their dispatch and the JIT set-up."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from drake_prioctl.controller import hierarchy as reference
from drake_prioctl.controller.stack import FixedStack
from drake_prioctl.fast import hierarchy_kernel, jit

needs_jit = pytest.mark.skipif(not jit.enabled(), reason=f"JIT off: {jit.disabled_because()}")
ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("Jbar", "Jbar_pinv", "Lambda", "Jbar_dot", "Jbar_Minv", "singular_damping")


def assert_same_hierarchy(got, want, tol=1e-10):
    """Every array of every level, Z_i, the splits and M⁻¹ agree to `tol` (relative to the
    array's size); σ too."""
    assert len(got.levels) == len(want.levels) and got.columns == want.columns
    assert got.method == want.method
    pairs = [(got.M_inv, want.M_inv), *zip(got.Z, want.Z, strict=True)]
    for a, b in zip(got.levels, want.levels, strict=True):
        pairs += [(getattr(a, f), getattr(b, f)) for f in FIELDS]
        assert a.sigma == pytest.approx(b.sigma, rel=tol, abs=tol)
    for x, y in pairs:
        assert (x is None) == (y is None)
        if x is not None:
            assert x.shape == y.shape
            assert np.abs(x - y).max() <= tol * max(1.0, np.abs(y).max())


def random_spd(rng, n=7):
    B = rng.standard_normal((n, n))
    return B @ B.T + 0.5 * np.eye(n)


def random_stack(rng, n_levels, n=7):
    """Level sizes of 1..3 rows summing to at most n − 1, random J_i and J̇_i."""
    dims = []
    for _ in range(n_levels):
        room = n - 1 - sum(dims) - (n_levels - len(dims) - 1)
        dims.append(int(rng.integers(1, min(3, room) + 1)))
    Js = [rng.standard_normal((d, n)) for d in dims]
    Jds = [rng.standard_normal((d, n)) for d in dims]
    return Js, Jds


def compiled(M, Js, *, M_dot=None, jacobian_dots=None, check=False, **kw):
    """The call through the one dispatch point, `FixedStack`, made for this call's set-up;
    with `check` (validation), the reference itself, as a FixedStack never validates per call."""
    if check:
        return reference.prioritize(M, Js, M_dot=M_dot, jacobian_dots=jacobian_dots, **kw)
    dims = [J.shape[0] for J in Js]
    stack = FixedStack(n=M.shape[0], dims=dims, with_dots=M_dot is not None, **kw)
    return stack(M, Js, M_dot, jacobian_dots)


def kernel_status(M, Md, Js, Jds, columns, blocks, with_dots, nullspace_dot, sigma_start=0.0):
    """The compiled kernel's own status for one call."""
    dims = tuple(J.shape[0] for J in Js)
    shape = hierarchy_kernel.layout(7, dims, columns, blocks, with_dots, nullspace_dot)
    params = hierarchy_kernel.params(sigma_start, 1e-10, 1e3)
    return hierarchy_kernel.run(shape, M, Md, Js, Jds, with_dots, params)[0]


def both(M, Js, **kw):
    """(compiled dispatch, numpy reference) of the same call, on the controller's path."""
    kw = dict(check=False, **kw)
    return compiled(M, Js, **kw), reference.prioritize(M, Js, **kw)


@needs_jit
def test_kernel_matches_reference_on_random_stacks_of_1_to_6_levels():
    """Eqs 6–15 and their derivatives from the kernel equal the numpy reference to 1e-10 for
    random SPD M, random stacks of 1–6 levels, with and without J̄̇_l, with and without the
    singularity handling's measure of σ (several tasks per level normalised by `blocks`)."""
    rng = np.random.default_rng(9)
    checked = 0
    for trial in range(60):
        n_levels = 1 + trial % 6
        M, Md = random_spd(rng), random_spd(rng) - random_spd(rng)
        Js, Jds = random_stack(rng, n_levels)
        columns = reference.prioritize(M, Js).columns
        blocks = tuple((1, J.shape[0] - 1) if J.shape[0] > 1 else (1,) for J in Js)
        handling = dict(sigma_start=0.02, sigma_end=0.005, blocks=blocks) if trial % 2 else {}
        for with_dots, nullspace_dot in ((True, True), (True, False), (False, True)):
            dots = dict(M_dot=Md, jacobian_dots=Jds) if with_dots else {}
            got, want = both(
                M, Js, columns=columns, nullspace_dot=nullspace_dot, **dots, **handling
            )
            if any(lv.singular_damping is not None for lv in want.levels):
                continue  # the reference took the singular branch: dispatch tested below
            status = kernel_status(
                M, Md, Js, Jds, columns, handling.get("blocks"), with_dots, nullspace_dot,
                handling.get("sigma_start", 0.0),
            )  # fmt: skip
            if status == hierarchy_kernel.OK:
                checked += 1
            assert_same_hierarchy(got, want)
    assert checked >= 120, checked


@needs_jit
def test_kernel_matches_reference_on_the_lwr():
    """On the LWR's own inertia at random configurations, with task rows taken from the real
    frame Jacobians of its links, the kernel equals the reference to 1e-10."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from drake_prioctl.models import make_model_plant

    plant = make_model_plant(robot="lwr4plus", time_step=0.0)
    ctx = plant.CreateDefaultContext()
    world = plant.world_frame()
    frames = [plant.GetFrameByName(f"lwr_{k}_link") for k in (4, 5, 7)]
    rng = np.random.default_rng(4)
    for trial in range(20):
        q = rng.uniform(-1.5, 1.5, plant.num_positions())
        plant.SetPositions(ctx, q)
        M = plant.CalcMassMatrix(ctx)
        rows = np.vstack(
            [
                plant.CalcJacobianSpatialVelocity(
                    ctx, JacobianWrtVariable.kV, f, np.zeros(3), world, world
                )
                for f in frames
            ]
        )  # (18, 7)
        n_levels = 1 + trial % 6
        picks = rng.permutation(rows.shape[0])[: min(n_levels + 1 + trial % 3, 6)]
        sizes = np.array_split(picks, n_levels)
        sizes = [s for s in sizes if s.size]
        Js = [rows[s] for s in sizes]
        Jds = [rng.standard_normal(J.shape) for J in Js]
        Md = 0.1 * (random_spd(rng) - random_spd(rng))
        try:
            columns = reference.prioritize(M, Js).columns
        except reference.HierarchyError:
            continue  # dependent rows picked
        got, want = both(M, Js, M_dot=Md, jacobian_dots=Jds, columns=columns)
        assert_same_hierarchy(got, want)


@needs_jit
def test_dispatch_returns_the_reference_where_the_kernel_does_not_apply():
    """SVD bases, damping, validation (check=True), splits left to choose, a level near a
    singularity and an ill-conditioned split all give exactly the reference's result."""
    rng = np.random.default_rng(2)
    M, Md = random_spd(rng), random_spd(rng)
    Js, Jds = random_stack(rng, 2)
    columns = reference.prioritize(M, Js).columns
    dots = dict(M_dot=Md, jacobian_dots=Jds)
    for kw in (
        dict(method="svd", columns=columns, check=False),
        dict(damping=0.05, columns=columns, check=False),
        dict(columns=columns, check=True),
        dict(columns=None, check=False),
    ):
        got = compiled(M, Js, **dots, **kw)
        assert_same_hierarchy(got, reference.prioritize(M, Js, **dots, **kw), tol=0.0)

    # A level near a singularity: level 2 repeats level 1's direction up to 1e-4.
    J1 = rng.standard_normal((1, 7))
    near = [J1, J1 + 1e-4 * rng.standard_normal((1, 7))]
    kw = dict(columns=((0,), (0, 1)), sigma_start=0.05, sigma_end=0.01, check=False)
    status = kernel_status(M, Md, near, Jds[:1] * 2, kw["columns"], None, True, True, 0.05)
    assert status == hierarchy_kernel.LEVEL_NEAR_SINGULAR
    got = compiled(M, near, **kw)
    want = reference.prioritize(M, near, **kw)
    assert want.levels[1].singular_damping is not None
    assert_same_hierarchy(got, want, tol=0.0)
    # Without the handling that level raises, from the kernel's dispatch as from the reference.
    with pytest.raises(reference.HierarchyError, match="level 2"):
        compiled(M, [J1, 2.0 * J1], columns=((0,), (0, 1)))

    # An ill-conditioned split (A1 nearly singular) is re-chosen by the reference.
    A = rng.standard_normal((2, 7))
    A[1, :2] = A[0, :2] * (1.0 + 1e-6)
    kw = dict(columns=((0, 1),), check=False)
    status = kernel_status(M, M, [A], [A], kw["columns"], None, False, False)
    assert status == hierarchy_kernel.SPLIT_ILL_CONDITIONED
    got = compiled(M, [A], **kw)
    assert got.columns != ((0, 1),)
    assert_same_hierarchy(got, reference.prioritize(M, [A], **kw), tol=0.0)


def assert_identical_hierarchy(got, want):
    """Every array, σ, Z_i, the splits and M⁻¹ equal bit for bit."""
    assert got.columns == want.columns and got.method == want.method
    assert np.array_equal(got.M_inv, want.M_inv)
    for a, b in zip(got.Z, want.Z, strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(got.levels, want.levels, strict=True):
        assert a.sigma == b.sigma
        for f in FIELDS:
            x, y = getattr(a, f), getattr(b, f)
            assert (x is None) == (y is None) and (x is None or np.array_equal(x, y))


@needs_jit
def test_fixed_stack_is_prioritize_bit_for_bit_and_falls_back_with_it(monkeypatch):
    """`FixedStack` (TaskHierarchy's per-tick call) returns `prioritize`'s Hierarchy on
    the kernel's path (1 to 4 levels, with and without derivatives, with the singularity
    handling's blocks), and hands the call to `prioritize` — the reference — when the kernel
    gives the tick back, when the call does not fit its set-up, and for a set-up the kernel
    does not cover (svd)."""
    rng = np.random.default_rng(11)
    for n_levels in (1, 2, 3, 4):
        Js, Jds = random_stack(rng, n_levels)
        M, Md = random_spd(rng), random_spd(rng) - random_spd(rng)
        dims = [J.shape[0] for J in Js]
        columns = tuple(tuple(range(sum(dims[: i + 1]))) for i in range(n_levels))
        for with_dots in (False, True):
            dots = dict(M_dot=Md, jacobian_dots=Jds) if with_dots else {}
            kw = dict(columns=columns, nullspace_dot=False, sigma_start=1e-3, sigma_end=5e-4)
            kw["blocks"] = tuple((d,) for d in dims)
            fixed = FixedStack(n=7, dims=dims, with_dots=with_dots, **kw)
            assert fixed.compiled
            want = reference.prioritize(M, Js, check=False, **dots, **kw)
            got = fixed(M, Js, dots.get("M_dot"), dots.get("jacobian_dots"))
            assert_same_hierarchy(got, want)
    # The kernel hands the tick back, a call with the wrong sizes, an svd set-up: `prioritize`.
    calls = []
    from drake_prioctl.controller import stack as stack_module

    monkeypatch.setattr(
        stack_module,
        "prioritize",
        lambda *a, **k: calls.append(k) or reference.prioritize(*a, **k),
    )
    fixed = FixedStack(n=7, dims=dims, with_dots=True, **kw)
    with monkeypatch.context() as m:
        m.setattr(hierarchy_kernel, "_kernel", lambda *a: (hierarchy_kernel.SINGULAR_INVERSE, None))
        assert_identical_hierarchy(
            fixed(M, Js, Md, Jds),
            reference.prioritize(M, Js, M_dot=Md, jacobian_dots=Jds, check=False, **kw),
        )
    assert calls and calls[-1]["check"] is False and calls[-1]["columns"] == columns
    fixed(M, Js, None, None)  # without the derivatives it was made for
    assert len(calls) == 2
    svd = FixedStack(n=7, dims=dims, with_dots=False, method="svd")
    assert not svd.compiled
    assert_identical_hierarchy(svd(M, Js), reference.prioritize(M, Js, method="svd", check=False))
    assert len(calls) == 3


def test_numpy_path_when_the_jit_is_switched_off():
    """With DRAKE_PRIOCTL_JIT=0 numba is not even imported, and the dispatch gives the
    reference's result."""
    code = (
        "import sys, numpy as np\n"
        "from drake_prioctl.controller import hierarchy\n"
        "from drake_prioctl.controller.stack import FixedStack\n"
        "from drake_prioctl.fast import jit\n"
        "assert not jit.enabled() and 'numba' not in sys.modules, jit.disabled_because()\n"
        "rng = np.random.default_rng(0)\n"
        "B = rng.standard_normal((7, 7)); M = B @ B.T + np.eye(7)\n"
        "Js = [rng.standard_normal((2, 7)), rng.standard_normal((1, 7))]\n"
        "cols = hierarchy.prioritize(M, Js).columns\n"
        "a = FixedStack(n=7, dims=[2, 1], with_dots=False, columns=cols)(M, Js)\n"
        "b = hierarchy.prioritize(M, Js, columns=cols, check=False)\n"
        "assert all((x.Jbar_pinv == y.Jbar_pinv).all() for x, y in zip(a.levels, b.levels))\n"
        "print('numpy path')\n"
    )
    env = dict(os.environ, DRAKE_PRIOCTL_JIT="0")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert "numpy path" in out.stdout and "compiling" not in out.stderr


def test_cache_dir_falls_back_to_a_temporary_folder_when_not_writable(tmp_path):
    """NUMBA_CACHE_DIR is honoured when writable; the per-user cache folder is the default;
    an unwritable choice falls back to a writable folder in the temporary directory."""
    wanted = tmp_path / "numba-cache"
    assert jit.choose_cache_dir({"NUMBA_CACHE_DIR": str(wanted)}) == wanted
    assert jit.choose_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == (
        tmp_path / "drake-prioctl" / "numba"
    )
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    for env in ({"NUMBA_CACHE_DIR": str(blocker / "numba")}, {"XDG_CACHE_HOME": str(blocker)}):
        got = jit.choose_cache_dir(env)
        assert blocker not in got.parents and got.is_dir()
        assert jit._writable(got)


def test_first_call_says_it_compiles_and_falls_back_when_compiling_fails(monkeypatch, capsys):
    """A first call that takes long is announced on stderr once; one that fails turns the JIT
    off with a single warning and reports False, so the callers take the numpy path."""
    import time

    monkeypatch.setattr(jit, "_numba", object())  # pretend numba is there
    monkeypatch.setattr(jit, "_noticed", False)
    monkeypatch.setattr(jit, "NOTICE_AFTER", 0.02)
    assert jit.first_call("a slow kernel", lambda: time.sleep(0.2))
    assert jit.first_call("another slow kernel", lambda: time.sleep(0.2))
    err = capsys.readouterr().err
    assert err.count("compiling the controller kernels (once per machine") == 1
    assert "a slow kernel compiled in" in err

    def broken():
        raise TypeError("cannot type this\nsecond line")

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert not jit.first_call("a broken kernel", broken)
        assert not jit.enabled()
        assert not jit.first_call("a broken kernel", broken)
    assert len(caught) == 1 and "a broken kernel failed: TypeError" in str(caught[0].message)
    assert "numpy path" in str(caught[0].message)


@needs_jit
@pytest.mark.parametrize("discretisation", ["trapezoidal", "momentum_balance"])
def test_observer_kernel_matches_the_numpy_step(discretisation):
    """The compiled observer step gives the memory of `reference_step` to 1e-12 (the same
    arithmetic in the same order), over random dynamics, actuation and contact."""
    from types import SimpleNamespace

    from drake_prioctl.controller.observer import MomentumObserver
    from drake_prioctl.fast import observer_kernel

    assert observer_kernel.available()
    rng = np.random.default_rng(3)
    n = 7
    obs = MomentumObserver(
        num_velocities=n, gain=rng.uniform(20, 80, n), time_step=1e-3,
        discretisation=discretisation,
    )  # fmt: skip
    for _ in range(20):
        dyn = SimpleNamespace(
            M=random_spd(rng),
            v=rng.standard_normal(n),
            M_dot=rng.standard_normal((n, n)),
            Cv=rng.standard_normal(n),
            tau_g=rng.standard_normal(n),
        )
        memory = np.concatenate([[1.0], rng.standard_normal(4 * n + n * n)])
        tau, contact = rng.standard_normal(n), rng.standard_normal(n)
        got = obs.step(memory, dyn, tau, contact)
        want = obs.reference_step(memory, dyn, tau, contact)
        assert got.shape == want.shape
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max())


@needs_jit
@pytest.mark.parametrize("case", ["case2", "case3"])
def test_task_hierarchy_port_runs_the_kernel_and_matches_the_reference(case, monkeypatch):
    """TaskHierarchy's `hierarchy` output, at moving states near the paper's q_d, takes the
    kernel (status OK every tick) and equals the snapshot computed with the numpy reference:
    every level's arrays, σ, the biases J̄̇_i q̇ and the task velocities, to 1e-10."""
    from pydrake.common.value import AbstractValue
    from pydrake.multibody.plant import MultibodyPlant

    from drake_prioctl.builder import make_tasks
    from drake_prioctl.controller.dynamics import ArmDynamicsSystem
    from drake_prioctl.controller.hierarchy_system import TaskHierarchy
    from drake_prioctl.models import PAPER_Q, add_robot
    from drake_prioctl.scenarios import load_scenario, resolved

    scenario = resolved(load_scenario(case))
    plant = MultibodyPlant(1e-3)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    dut = TaskHierarchy(
        plant=plant,
        levels=make_tasks(plant, scenario),
        q_reference=scenario.q_initial,
        method=scenario.hierarchy.method,
        damping=scenario.hierarchy.damping,
        sigma_start=scenario.hierarchy.singular_start,
        sigma_end=scenario.hierarchy.singular_end,
    )
    dynamics = ArmDynamicsSystem(plant=plant)
    statuses = []
    kernel = hierarchy_kernel._kernel

    def recording_kernel(*args):
        out = kernel(*args)
        statuses.append(out[0])
        return out

    monkeypatch.setattr(hierarchy_kernel, "_kernel", recording_kernel)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = np.r_[np.asarray(PAPER_Q) + 0.1 * rng.standard_normal(7), rng.standard_normal(7)]
        dctx = dynamics.CreateDefaultContext()
        dynamics.GetInputPort("state_estimated").FixValue(dctx, x)
        dyn = dynamics.GetOutputPort("arm_dynamics").Eval(dctx)
        got = dut.compute(dyn)
        with monkeypatch.context() as m:  # every tick handed back to the reference
            m.setattr(
                hierarchy_kernel, "_kernel", lambda *a: (hierarchy_kernel.SINGULAR_INVERSE, None)
            )
            want = dut.compute(dyn)
        ctx = dut.CreateDefaultContext()
        dut.GetInputPort("arm_dynamics").FixValue(ctx, AbstractValue.Make(dyn))
        through_port = dut.GetOutputPort("hierarchy").Eval(ctx)
        for snap in (got, through_port):
            assert_same_hierarchy(snap.hierarchy, want.hierarchy)
            for a, b in zip(snap.bias + snap.xdot_bar, want.bias + want.xdot_bar, strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    assert statuses == [hierarchy_kernel.OK] * 10


@pytest.mark.slow
def test_a_fresh_cache_compiles_once_and_says_so(tmp_path):
    """With an empty NUMBA_CACHE_DIR the first process compiles the kernels and says so on
    stderr; the second loads them from that folder without the notice."""
    code = (
        "import numpy as np\n"
        "from drake_prioctl.fast import hierarchy_kernel, jit, observer_kernel\n"
        "assert hierarchy_kernel.warm_up() and observer_kernel.available()\n"
        "print(jit.cache_dir())\n"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("DRAKE_PRIOCTL_JIT", None)
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT
        )
        for _ in range(2)
    ]
    for out in runs:
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == str(tmp_path / "cache")
    assert "compiling the controller kernels (once per machine" in runs[0].stderr
    assert "compiling" not in runs[1].stderr
    assert any((tmp_path / "cache").rglob("*.nbi"))


def test_numpy_path_with_one_warning_when_numba_is_missing():
    """Without an importable numba, importing the kernels warns once, naming the cause, and the
    dispatch and the observer take the numpy path."""
    code = (
        "import sys, warnings\n"
        "class NoNumba:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'numba' or name.startswith('numba.'):\n"
        "            raise ImportError('numba blocked for the test')\n"
        "sys.meta_path.insert(0, NoNumba())\n"
        "warnings.simplefilter('always')\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    from drake_prioctl.fast import hierarchy_kernel, jit, observer_kernel\n"
        "assert not jit.enabled() and not observer_kernel.available()\n"
        "assert len(caught) == 1, [str(w.message) for w in caught]\n"
        "print(caught[0].message)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={k: v for k, v in os.environ.items() if k != "DRAKE_PRIOCTL_JIT"},
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert "numba could not be imported" in out.stdout and "numpy path" in out.stdout
