"""The sampled loops the controller closes, as linear maps from one tick to the next (numpy only).

Each model is one tick of the loop written out in the order the simulated robot and the
controller run it (drake 1.51.1, measured; `docs/check.md`):

- the plant's discrete step is semi-implicit Euler: v(n+1) = v(n) + h a(n), x(n+1) = x(n) +
  h v(n+1), with a(n) the acceleration applied over the step — the command of tick n − d with
  d ticks of command delay;
- the command of tick n reads the measurement of the state x(n): the plant's own state, or the
  sampled encoders and velocity estimate v_m(n) = α v_m(n−1) + (1 − α)(q_m(n) − q_m(n−1))/h,
  which with semi-implicit Euler is α v_m(n−1) + (1 − α) v(n);
- the observer (eq 21) integrates the step just taken: with the plant's own state it reads
  x(n+1) and the torque of the step n → n+1, and tick n+1 uses its r; with a sampled
  measurement it reads them one tick later (tick n+1 uses the r of the step n−1 → n);
- the force integral of eq 23 and the F/T sensor's filter are advanced by the same periodic
  update, which sees the contact force of the step just taken.

Coordinates are a task's, decoupled by Λ̄ (eq 20): the state is the error x (m values), its
rate and the sampled loop's memory. A position or orientation task, the null space (eq 36) and
the §5.4 fallback are second-order loops with gain matrices; the force task of eq 23 presses on
a contact that is either compliant (stiffness k_e, eq 40) or held (the tool stuck by friction,
or a rigid surface: the contact force is what the arm pushes with, within the step).

A model is built as a function `step(state) -> state` of named blocks; being linear, its matrix
is that function applied to the unit vectors. `spectrum` gives what the report shows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

#: |z| at or above this is not asymptotically stable (a pole on the unit circle does not decay).
UNIT = 1.0 - 1e-9


@dataclasses.dataclass(frozen=True)
class Sampling:
    """How the sampled loop runs.

    Args:
        h: the controller period and plant step [s].
        delay: d, ticks between the command and the motors (jitter included at its worst).
        measured: the controller reads a sampled measurement (encoders, a velocity estimate)
            rather than the plant's state; the observer then reads it one tick later.
        velocity_pole: α of the velocity estimate's low-pass filter (0: none).
        observer_gain: K_obs [1/s]; 0: no observer in the loop.
        trapezoidal: the observer's discretisation: the trapezoidal rule of Appendix A, else
            the momentum balance (forward Euler for r).
        compensate: the observer terms of eqs 23–25 are in the task commands.
        force_pole: α of the F/T sensor's low-pass filter (0: none).
        contact_pole: α of the observer's filter on the measured contact (0: none).
        tool_mass: the tool's mass [kg], whose m·a the F/T sensor reads with the contact.
    """

    h: float
    delay: int = 0
    measured: bool = False
    velocity_pole: float = 0.0
    observer_gain: float = 0.0
    trapezoidal: bool = True
    compensate: bool = True
    force_pole: float = 0.0
    contact_pole: float = 0.0
    tool_mass: float = 0.0


class _Blocks:
    """Named blocks of a state vector: `blocks["v"]` is the slice of block "v"."""

    def __init__(self, sizes: dict[str, int]):
        self.slices, start = {}, 0
        for name, size in sizes.items():
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start

    def split(self, states: np.ndarray) -> dict[str, np.ndarray]:
        return {name: states[s] for name, s in self.slices.items()}

    def join(self, blocks: dict[str, np.ndarray], columns: int) -> np.ndarray:
        out = np.zeros((self.size, columns))
        for name, s in self.slices.items():
            out[s] = blocks[name]
        return out


def _matrix(blocks: _Blocks, step: Callable[[dict], dict]) -> np.ndarray:
    """The matrix of the linear map `step` on the state of `blocks`: `step` is written for one
    state, each block (m,), and applied here to all the unit vectors at once, each block
    (m, size) — the arithmetic is the same column by column."""
    return blocks.join(step(blocks.split(np.eye(blocks.size))), blocks.size)


def _observer(K: float, h: float, trapezoidal: bool, I, r, momentum, known):
    """One observer step in task coordinates: (I', r') from the integral I and the residual r
    before it, the momentum read (p − p(0), per unit inertia) and the known acceleration of the
    step (the torque held over it, less the contact it excludes)."""
    if trapezoidal:  # Appendix A: the held terms exactly, r by the trapezoid (eq A.3)
        r_new = 2.0 * K * (momentum - I - h * known - 0.5 * h * r) / (2.0 + K * h)
        return I + h * known + 0.5 * h * (r + r_new), r_new
    I_new = I + h * known + h * r  # the momentum balance: forward Euler for r
    return I_new, K * (momentum - I_new)


def second_order_loop(kp, kd, s: Sampling, *, observer: bool = True) -> np.ndarray:
    """The sampled loop ë = a_c, a_c = −K_p e − K_d ė_m − ρ of a position or orientation task
    (eqs 24–25), the null space (eq 36) or the joint impedance of §5.4.

    `kp`, `kd` are (m, m) gain matrices (or scalars) per unit of the coordinates' inertia:
    K_pp and K_pd of a task, Λ̄_l⁻¹ Z K Zᵀ and Λ̄_l⁻¹ B of the null space. With `observer`
    and `s.compensate`, ρ is the observer's term −Λ̄⁻¹J̄^#ᵀr, which in these coordinates is
    the residual of the task's own momentum; the null space is never compensated.
    """
    kp, kd = np.atleast_2d(np.asarray(kp, float)), np.atleast_2d(np.asarray(kd, float))
    m, h, d = kp.shape[0], s.h, s.delay
    compensated = observer and s.compensate and s.observer_gain > 0.0
    sizes = {"x": m, "v": m, "vm": m, "I": m, "r": m, "a_prev": m}
    sizes.update({f"u{j}": m for j in range(d)})  # u0 = u(n−1) … u_{d−1} = u(n−d)
    blocks = _Blocks(sizes)

    def step(b: dict) -> dict:
        u = -kp @ b["x"] - kd @ b["vm"] - (b["r"] if compensated else 0.0)
        a = b[f"u{d - 1}"] if d else u
        v1 = b["v"] + h * a
        out = {"x": b["x"] + h * v1, "v": v1}
        out["vm"] = s.velocity_pole * b["vm"] + (1.0 - s.velocity_pole) * v1
        if s.measured:  # the observer reads the sample one tick old, and that step's torque
            momentum, known = b["vm"], b["a_prev"]
        else:
            momentum, known = v1, a
        out["I"], out["r"] = _observer(
            s.observer_gain, h, s.trapezoidal, b["I"], b["r"], momentum, known
        )
        if not compensated:  # the residual then acts on nothing: not a state of this loop
            out["I"], out["r"] = 0.0 * b["I"], 0.0 * b["r"]
        out["a_prev"] = a
        for j in range(d):
            out[f"u{j}"] = u if j == 0 else b[f"u{j - 1}"]
        return out

    return _matrix(blocks, step)


def force_loop(
    kp: float,
    ki: float,
    kd: float,
    s: Sampling,
    *,
    mass: float,
    stiffness: float | None,
    damping: float = 0.0,
) -> np.ndarray:
    """The sampled force loop of eq 23 along one pressing direction, linearized at f_d.

    y is the penetration (positive into the surface) and F the contact force the tool exerts
    on it (|f_f| on this axis). The command is ÿ_c = K_fp (f_d − F_m) + K_fi ∫(f_d − F_m) −
    K_fd ẏ_m − ρ and the arm pushes with `mass` · ÿ_c + F_m (the measured J̄_fᵀf_f of eq 19).

    `stiffness` k_e (and `damping` c_e) is a compliant contact, solved implicitly over the step
    as the plant's contact solver does: mass (v(n+1) − v(n)) = h (push − k_e y(n+1) − c_e
    v(n+1)), and `mass` is the inertia along the axis when the level's other rows are
    controlled, 1/(Λ̄⁻¹)_ff. `stiffness` None is the held contact: nothing moves, so the contact
    force of the step is the push itself, and `mass` is the tip's inertia with all its
    directions held, (Λ_c)_ff; K_fd then has nothing to act on.
    """
    h, d = s.h, s.delay
    compensated = s.compensate and s.observer_gain > 0.0
    held = stiffness is None
    names = ["y", "v", "vm", "F", "a_tool", "Fm", "seen", "Fc", "J", "I", "r", "p_prev"]
    sizes = dict.fromkeys(names, 1)
    sizes.update({f"c{j}": 1 for j in range(d)})
    blocks = _Blocks(sizes)

    def sensor(F, a_tool):  # the F/T reading of a step: the contact and the tool's own m·a
        return F + s.tool_mass * a_tool

    def step(b: dict) -> dict:
        F_m = b["Fm"] if s.force_pole else sensor(b["F"], b["a_tool"])
        # ρ in force units (Λ̄ρ along this axis): what the observer says the contact term is off.
        r_force = mass * b["r"] if compensated else 0.0
        accel = -kp * F_m + ki * b["J"] - kd * b["vm"]
        push = mass * accel + F_m - r_force
        applied = b[f"c{d - 1}"] if d else push
        out = {}
        if held:
            v1, y1, F1 = 0.0 * b["v"], 0.0 * b["y"], applied  # y is not a state then
        else:
            k, c = float(stiffness), float(damping)
            v1 = (mass * b["v"] + h * (applied - k * b["y"])) / (mass + h * c + h * h * k)
            y1 = b["y"] + h * v1
            F1 = k * y1 + c * v1
        a_tool = (v1 - b["v"]) / h
        out.update(y=y1, v=v1, F=F1, a_tool=a_tool)
        out["vm"] = s.velocity_pole * b["vm"] + (1.0 - s.velocity_pole) * v1
        raw = sensor(F1, a_tool)  # the reading the update sees: the step just taken
        out["Fm"] = s.force_pole * b["Fm"] + (1.0 - s.force_pole) * raw
        # The integral is advanced by the update too: with a filter it reads the filter's
        # state before the update, else the raw reading of the step just taken.
        integrand = -(b["Fm"] if s.force_pole else raw)
        out["J"] = b["J"] + h * integrand
        # The observer excludes the contact it reads: the sensor's output as the update sees
        # it (held one tick with a sampled measurement, like the torque), through the
        # observer's own filter (feedthrough), integrated like the torque.
        seen = b["Fm"] if s.force_pole else raw
        out["seen"] = seen
        u = b["seen"] if s.measured else seen
        out["Fc"] = s.contact_pole * b["Fc"] + (1.0 - s.contact_pole) * u
        if s.measured:
            momentum, known = b["vm"], (b["p_prev"] - out["Fc"]) / mass
        else:
            momentum, known = v1, (applied - out["Fc"]) / mass
        out["I"], out["r"] = _observer(
            s.observer_gain, h, s.trapezoidal, b["I"], b["r"], momentum, known
        )
        if not compensated:
            out["I"], out["r"] = 0.0 * b["I"], 0.0 * b["r"]
        out["p_prev"] = applied
        for j in range(d):
            out[f"c{j}"] = push if j == 0 else b[f"c{j - 1}"]
        return out

    return _matrix(blocks, step)


@dataclasses.dataclass(frozen=True)
class Spectrum:
    """What the report shows of a sampled loop.

    Attributes:
        radius: max |z| over the poles (< 1: asymptotically stable).
        margin: 1 − radius, how far inside the unit circle the slowest pole lies.
        damping: the smallest damping ratio ζ of the poles, each read as s = ln(z)/h.
        poles: the poles, largest |z| first.
    """

    radius: float
    margin: float
    damping: float
    poles: np.ndarray

    @property
    def stable(self) -> bool:
        return self.radius < UNIT


def spectrum(A: np.ndarray) -> Spectrum:
    """The poles of a sampled loop's matrix and their stability margin and damping."""
    if not np.all(np.isfinite(A)):
        return Spectrum(np.inf, -np.inf, -np.inf, np.array([np.inf]))
    z = np.linalg.eigvals(A)
    z = z[np.argsort(-np.abs(z))]
    radius = float(np.abs(z[0])) if z.size else 0.0
    live = z[np.abs(z) > 1e-9]  # poles at 0 are memory the loop overwrites (deadbeat)
    zeta = [_damping(p) for p in live]
    return Spectrum(radius, 1.0 - radius, min(zeta) if zeta else 1.0, z)


def radius(A: np.ndarray) -> float:
    """The largest |z| of a loop's matrix (`spectrum`'s radius)."""
    return spectrum(A).radius


def _damping(z: complex) -> float:
    """ζ of the pole z: s = ln(z) (per tick), ζ = −Re s / |s|; 1 for z = 1 exactly."""
    s = np.log(complex(z))
    return float(-s.real / abs(s)) if abs(s) > 0 else 1.0


def damping_ratio(z: complex, h: float) -> float:
    """ζ of one discrete pole at period h (independent of h: the ratio of ln z)."""
    del h
    return _damping(z)


def boundary(
    radius: Callable[[float], float],
    value: float,
    *,
    top: float = 1e15,
    floor: float = 1e-12,
    iterations: int = 60,
) -> float | None:
    """The gain g* where the loop's pole radius crosses 1, searched from `value` on a log scale
    and assuming the loop is stable for g < g* (the gain's stable range is (0, g*)).

    Returns None when it is stable up to `top` times `value`, or unstable at every gain down
    to `floor` (absolute: an absurd value, 1e300, still finds its bound).
    """
    stable = lambda g: radius(g) < UNIT  # noqa: E731
    lo = hi = float(value)
    if not (np.isfinite(lo) and lo > 0.0):
        return None
    if stable(lo):
        while stable(hi):
            lo, hi = hi, hi * 10.0
            if hi > top * value:
                return None
    else:
        while not stable(lo):
            hi, lo = lo, lo / 10.0
            if lo < floor:
                return None
    for _ in range(iterations):
        mid = lo * np.sqrt(hi / lo)  # the geometric mean, without under- or overflow
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
        if hi / lo < 1.0 + 1e-7:  # far finer than the 3 digits the report shows
            break
    return float(lo)


def observer_pole(gain: float, h: float, trapezoidal: bool) -> float:
    """The pole of the residual's own dynamics (eq 22) per tick: (2 − K h)/(2 + K h) for the
    trapezoidal rule (stable for every K > 0, negative — alternating — beyond K h = 2), 1 − K h
    for the momentum balance's forward Euler (stable below K h = 2, alternating beyond 1)."""
    kh = gain * h
    return (2.0 - kh) / (2.0 + kh) if trapezoidal else 1.0 - kh
