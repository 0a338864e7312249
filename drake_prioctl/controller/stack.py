"""The one place that chooses between the compiled eqs 6–15 and the numpy reference.

`FixedStack` is `hierarchy.prioritize` for one set-up fixed at construction (level sizes, column
splits, options), as `TaskHierarchy` calls it every tick. It runs the compiled kernel of
`drake_prioctl.fast.hierarchy_kernel` when the set-up is the kernel's — Ott's basis, no damping,
every split given — and the JIT is on, and the reference whenever the kernel hands a tick back;
the result is the same `Hierarchy` either way (tests/test_kernels.py holds them to 1e-9).
"""

from collections.abc import Sequence

from drake_prioctl.controller.bases import check_columns
from drake_prioctl.controller.hierarchy import Hierarchy, Level, prioritize
from drake_prioctl.fast import hierarchy_kernel as kernel
from drake_prioctl.fast.records import record


def _kernel_setup(n: int, dims: Sequence[int], options: dict):
    """The validated splits when `options` are the kernel's set-up, else None."""
    columns = options.get("columns")
    if options.get("method", "ott") != "ott" or options.get("damping", 0.0) != 0.0:
        return None
    if columns is None or len(columns) != len(dims) or not all(columns):
        return None
    splits, m = [], 0
    for i, cols in enumerate(columns):
        m += dims[i]
        splits.append(check_columns(cols, m, n, i))
    return tuple(splits) if kernel.warm_up() else None


class FixedStack:
    """``FixedStack(n=..., dims=..., with_dots=..., **options)(M, jacobians, M_dot,
    jacobian_dots)`` is ``prioritize(M, jacobians, M_dot=M_dot, jacobian_dots=jacobian_dots,
    check=False, **options)``: the same `Hierarchy`, from the compiled kernel where it applies.

    Args:
        n: nv.
        dims: each level's n_i.
        with_dots: whether calls pass M_dot and the J̇_i.
        options: the other keyword arguments of `prioritize` (``columns``, ``method``, …);
            ``check`` is False: the set-up is validated here, once.
    """

    def __init__(self, *, n: int, dims: Sequence[int], with_dots: bool, **options):
        self._options = dict(options, check=False)
        self._with_dots = bool(with_dots)
        self._dims = [int(d) for d in dims]
        self._plan = self._params = None
        splits = _kernel_setup(n, self._dims, options)
        if splits is None:
            return
        blocks = options.get("blocks")
        blocks = None if blocks is None else tuple(tuple(int(s) for s in b) for b in blocks)
        nullspace_dot = bool(options.get("nullspace_dot", True))
        self._plan = kernel.layout(
            n, tuple(self._dims), splits, blocks, self._with_dots, nullspace_dot
        )
        self._params = kernel.params(
            float(options.get("sigma_start", 0.0)),
            float(options.get("rank_tol", 1e-10)),
            float(options.get("reselect_condition", 1e3)),
        )

    @property
    def compiled(self) -> bool:
        """Whether calls try the compiled kernel first."""
        return self._plan is not None

    def __call__(self, M, jacobians, M_dot=None, jacobian_dots=None) -> Hierarchy:
        plan = self._plan
        with_dots = self._with_dots
        if (
            plan is not None
            and (M_dot is not None) is with_dots
            and (jacobian_dots is not None) is with_dots
            and [J.shape[0] for J in jacobians] == self._dims
        ):
            status, buf = kernel.run(
                plan, M, M_dot, jacobians, jacobian_dots, with_dots, self._params
            )
            if status == kernel.OK:
                return unpack(plan, buf, jacobians, jacobian_dots, with_dots)
        return prioritize(M, jacobians, M_dot=M_dot, jacobian_dots=jacobian_dots, **self._options)


def _level(Jbar, Jbar_pinv, Lambda, Jbar_dot, Jbar_Minv, sigma) -> Level:
    """`Level(...)` as a `record`: a tick builds one per level."""
    return record(
        Level,
        Jbar=Jbar,
        Jbar_pinv=Jbar_pinv,
        Lambda=Lambda,
        Jbar_dot=Jbar_dot,
        Jbar_Minv=Jbar_Minv,
        sigma=sigma,
        singular_damping=None,
    )


def unpack(plan, buf, Js, Jds, with_dots) -> Hierarchy:
    """The `Hierarchy` held by the kernel's buffer: views into it, level 1 sharing J_1 and J̇_1."""
    tasks, zs, null, minv = plan.views
    view = kernel.view
    levels = []
    for Jbar, Jpinv, Lam, Jbar_dot, JMinv, sig in tasks:
        if Jbar:
            jbar = view(buf, Jbar)
            jbar_dot = view(buf, Jbar_dot) if Jbar_dot else None
        else:
            jbar = Js[0]
            jbar_dot = Jds[0] if with_dots else None
        sigma = float(buf[sig])
        levels.append(
            _level(jbar, view(buf, Jpinv), view(buf, Lam), jbar_dot, view(buf, JMinv), sigma)
        )
    Zs = tuple(view(buf, z) for z in zs)
    S, W, dS, WZ = null
    dS = view(buf, dS) if dS else None
    levels.append(_level(view(buf, S), Zs[-1].T, view(buf, W), dS, view(buf, WZ), 1.0))
    return record(
        Hierarchy,
        levels=tuple(levels),
        Z=Zs,
        columns=plan.columns,
        M_inv=view(buf, minv),
        method="ott",
    )
