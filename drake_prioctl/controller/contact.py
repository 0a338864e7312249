"""Where was the arm pushed: the contact link, point and force from the observer's residual r.

Isolation, then a candidate-point fit (after the Contact Particle Filter's measurement step,
Manuelli and Tedrake, IROS 2016, without its particles):

- isolation: a contact on link k gives r = Jcᵀ f with zeros beyond joint k (De Luca and Mattone
  2005), so the contact is on the link after the last joint whose residual is significant;
- localization: candidate points sampled on that link's collision shapes, each with a small
  constrained least-squares fit min ‖r − Jcᵀ f‖² with f pushing into the surface inside a
  friction cone; the best fit is the estimate, and every candidate that fits about as well is
  reported (the ambiguity), because on the links near the base r has fewer components than the
  contact has unknowns.

The math is numpy functions on arrays; `ContactEstimator` is the LeafSystem that calls them on
the controller's model plant (kinematics) and the robot's collision shapes, read at
construction from its model file parsed a second time with a SceneGraph.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Capsule, Cylinder, SceneGraph, Sphere
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, LeafSystem

from drake_prioctl.errors import ConfigError
from drake_prioctl.models import add_robot, get_robot
from drake_prioctl.scenarios import ContactEstimationConfig

#: The layout of the `contact_estimated` vector.
FIELDS = ("in_contact", "link", "point_W", "force_W", "fit_residual", "num_candidates", "spread_m")
SIZE = 11
RAYS = 16  # boundary rays of the friction cone tried when the unconstrained fit leaves it


# ---------------------------------------------------------------- surfaces
def _fibonacci(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (the Fibonacci sphere), (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5**0.5) * i
    s = np.sqrt(1.0 - z * z)
    return np.c_[s * np.cos(phi), s * np.sin(phi), z]


def _ring(radius: float, spacing: float) -> np.ndarray:
    m = max(6, int(np.ceil(2 * np.pi * radius / spacing)))
    a = 2 * np.pi * np.arange(m) / m
    return np.c_[np.cos(a), np.sin(a)]


def _disk(radius: float, spacing: float, z: float, nz: float) -> tuple[np.ndarray, np.ndarray]:
    points = [np.array([[0.0, 0.0, z]])]
    for rho in np.arange(spacing, radius + 1e-12, spacing):
        c = _ring(rho, spacing) * rho
        points.append(np.c_[c, np.full(len(c), z)])
    p = np.vstack(points)
    return p, np.tile([0.0, 0.0, nz], (len(p), 1))


def _cells(length: float, spacing: float) -> np.ndarray:
    """Cell centres along a segment of `length` centred at 0: no sample on an edge, whose
    normal would be ambiguous."""
    m = max(1, int(np.ceil(length / spacing)))
    return (np.arange(m) + 0.5) * length / m - length / 2


def _side(radius: float, length: float, spacing: float):
    zs = _cells(length, spacing)
    c = _ring(radius, spacing)
    n = np.c_[np.tile(c, (len(zs), 1)), np.zeros(len(zs) * len(c))]
    p = n * radius
    p[:, 2] = np.repeat(zs, len(c))
    return p, n


def sample_shape(shape, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on the surface of a Drake `shape` about `spacing` apart, and the outward unit
    normals there, in the shape's frame: (n, 3) each. Sphere, Capsule, Cylinder and Box."""
    if isinstance(shape, Sphere):
        n = _fibonacci(max(8, int(np.ceil(4 * np.pi * shape.radius() ** 2 / spacing**2))))
        return n * shape.radius(), n
    if isinstance(shape, Capsule):
        r, L = shape.radius(), shape.length()
        p, n = _side(r, L, spacing)
        u = _fibonacci(max(8, int(np.ceil(4 * np.pi * r * r / spacing**2))))
        u = u[np.abs(u[:, 2]) > 1e-9]
        caps = u * r + np.c_[np.zeros((len(u), 2)), np.sign(u[:, 2]) * L / 2]
        return np.vstack([p, caps]), np.vstack([n, u])
    if isinstance(shape, Cylinder):
        r, L = shape.radius(), shape.length()
        p, n = _side(r, L, spacing)
        top, nt = _disk(r - 0.5 * spacing, spacing, L / 2, 1.0)
        bottom, nb = _disk(r - 0.5 * spacing, spacing, -L / 2, -1.0)
        return np.vstack([p, top, bottom]), np.vstack([n, nt, nb])
    if isinstance(shape, Box):
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        points, normals = [], []
        for axis in range(3):
            a, b = [k for k in range(3) if k != axis]
            A, B = np.meshgrid(_cells(2 * half[a], spacing), _cells(2 * half[b], spacing))
            for sign in (-1.0, 1.0):
                p = np.zeros((A.size, 3))
                p[:, a], p[:, b], p[:, axis] = A.ravel(), B.ravel(), sign * half[axis]
                normal = np.zeros(3)
                normal[axis] = sign
                points.append(p)
                normals.append(np.tile(normal, (len(p), 1)))
        return np.vstack(points), np.vstack(normals)
    raise ConfigError(
        "contact_estimation",
        type(shape).__name__,
        "links of spheres, capsules, cylinders or boxes (the shapes whose surfaces are sampled)",
    )


@dataclasses.dataclass(frozen=True)
class LinkSurface:
    """The sampled collision surface of one link, in its body frame."""

    name: str
    points_B: np.ndarray  # (n, 3) [m]
    normals_B: np.ndarray  # (n, 3), outward


def link_surfaces(robot: str, spacing: float) -> list[LinkSurface]:
    """The sampled collision surfaces of the robot's moving links, link 1 first, read from its
    model file parsed with a SceneGraph (the controller's model plant has no geometry)."""
    plant = MultibodyPlant(0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_robot(plant, robot)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    surfaces = []
    for name in get_robot(robot).links:
        body = plant.GetBodyByName(name)
        points, normals = [], []
        for geometry in plant.GetCollisionGeometriesForBody(body):
            p, n = sample_shape(inspector.GetShape(geometry), spacing)
            X = inspector.GetPoseInFrame(geometry)  # the geometry in the body frame
            R = X.rotation().matrix()
            points.append(p @ R.T + X.translation())
            normals.append(n @ R.T)
        if points:
            surfaces.append(LinkSurface(name, np.vstack(points), np.vstack(normals)))
        else:
            surfaces.append(LinkSurface(name, np.zeros((0, 3)), np.zeros((0, 3))))
    return surfaces


# ---------------------------------------------------------------- the fit
def isolate(r: np.ndarray, threshold: np.ndarray) -> int:
    """The 1-based index of the last joint whose |r_j| passes its threshold; 0 for none."""
    significant = np.flatnonzero(np.abs(r) > threshold)
    return int(significant[-1]) + 1 if significant.size else 0


def _cross_matrices(d: np.ndarray) -> np.ndarray:
    """[d]× of each row of d (n, 3), as (n, 3, 3)."""
    cross = np.zeros((len(d), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2] = -d[:, 2], d[:, 1]
    cross[:, 1, 0], cross[:, 1, 2] = d[:, 2], -d[:, 0]
    cross[:, 2, 0], cross[:, 2, 1] = -d[:, 1], d[:, 0]
    return cross


def contact_jacobians_T(Jv: np.ndarray, Jw: np.ndarray, d_W: np.ndarray) -> np.ndarray:
    """Jcᵀ of points at offsets d_W (n, 3) from a body origin whose translational and angular
    Jacobians in world are Jv, Jw (3, nv): Jcᵀ f = Jvᵀ f + Jwᵀ (d × f), as (n, nv, 3)."""
    return Jv.T[None] + Jw.T[None] @ _cross_matrices(d_W)  # d × f = [d]× f


def normal_equations(
    r: np.ndarray, Jv: np.ndarray, Jw: np.ndarray, d_W: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """G = AᵀA (n, 3, 3) and b = Aᵀr (n, 3) of A = Jcᵀ at the offsets d_W, without forming A:
    A = Jᵀ B with J = [Jw; Jv] (6, nv) and B = [[d]×; I], so G = Bᵀ (J Jᵀ) B and b = Bᵀ J r
    — a 6×6 product per link and 3×3 ones per candidate (a few times faster)."""
    H_ww, H_wv, H_vv = Jw @ Jw.T, Jw @ Jv.T, Jv @ Jv.T
    g_w, g_v = Jw @ r, Jv @ r
    C = _cross_matrices(d_W)
    CT = np.swapaxes(C, 1, 2)
    n = len(d_W)
    # (n, 3, 3) times a fixed 3×3 as one product; batches of 3×3 by broadcasting (numpy's
    # batched matmul is slow on tiny matrices).
    CT_Hww = (CT.reshape(-1, 3) @ H_ww).reshape(n, 3, 3)
    CT_Hwv = (CT.reshape(-1, 3) @ H_wv).reshape(n, 3, 3)
    G = _bmm(CT_Hww, C) + CT_Hwv + np.swapaxes(CT_Hwv, 1, 2) + H_vv
    b = g_v + np.cross(g_w, d_W)  # [d]×ᵀ g_w = g_w × d
    return G, b


def _bmm(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X @ Y for batches of 3×3 matrices (n, 3, 3)."""
    return np.sum(X[:, :, :, None] * Y[:, None, :, :], axis=2)


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(n[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


def fit_forces(
    r: np.ndarray, A: np.ndarray, inward: np.ndarray, mu: float, max_force: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """For each candidate i, f_i = argmin ‖r − A_i f‖ over the friction cone about the inward
    normal (|f_t| ≤ μ f_n, f_n ≥ 0), and its residual norm ‖r − A_i f_i‖.

    A: (n, nv, 3) the candidates' Jcᵀ; inward: (n, 3) unit normals into the surface."""
    G = np.swapaxes(A, 1, 2) @ A
    b = (np.swapaxes(A, 1, 2) @ r[:, None])[..., 0]
    return fit_normal_equations(G, b, float(r @ r), inward, mu, max_force)


def fit_normal_equations(
    G: np.ndarray,
    b: np.ndarray,
    rr: float,
    inward: np.ndarray,
    mu: float,
    max_force: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """`fit_forces` from G = AᵀA, b = Aᵀr and rr = ‖r‖². A convex QP per candidate: the
    unconstrained optimum when it lies in the cone, else the best of `RAYS` rays on the cone's
    boundary (where the optimum then lies) or no force at all; a force above `max_force` [N]
    is scaled down to it."""
    # A relative ridge keeps links with fewer than 3 informative joints from huge forces.
    G_reg = G + 1e-9 * (np.trace(G, axis1=1, axis2=2)[:, None, None] + 1e-12) * np.eye(3)[None]
    f = np.linalg.solve(G_reg, b[..., None])[..., 0]
    fn = np.sum(f * inward, axis=1)
    ft = np.linalg.norm(f - fn[:, None] * inward, axis=1)
    inside = (fn >= 0) & (ft <= mu * fn + 1e-12)
    # ‖r − A f‖² = ‖r‖² − 2 bᵀf + fᵀG f.
    Gf = np.sum(G * f[:, None, :], axis=2)
    cost = rr - 2 * np.sum(b * f, axis=1) + np.sum(f * Gf, axis=1)
    out = ~inside
    if np.any(out):
        n_out, G_out, b_out = inward[out], G[out], b[out]
        u, w = _tangents(n_out)
        angle = 2 * np.pi * np.arange(RAYS) / RAYS
        rays = n_out[:, None] + mu * (
            np.cos(angle)[None, :, None] * u[:, None] + np.sin(angle)[None, :, None] * w[:, None]
        )  # (m, RAYS, 3)
        eb = np.sum(rays * b_out[:, None, :], axis=2)
        G_rays = np.sum(G_out[:, None, :, :] * rays[:, :, None, :], axis=3)  # (m, RAYS, 3)
        eGe = np.sum(G_rays * rays, axis=2)
        # A ray in G's null space (a link with fewer than 3 informative joints) moves nothing:
        # no gain, rather than 0/0. The gain never exceeds ‖r‖² (Cauchy–Schwarz).
        floor = 1e-12 * (np.trace(G_out, axis1=1, axis2=2)[:, None] + 1e-300)
        useful = (eb > 0) & (eGe > floor)
        eGe = np.where(useful, eGe, 1.0)
        gain = np.where(useful, np.minimum(eb * eb / eGe, rr), 0.0)  # cost drop on each ray
        best = np.argmax(gain, axis=1)
        rows = np.arange(len(best))
        scale = np.where(useful[rows, best], eb[rows, best] / eGe[rows, best], 0.0)
        f[out] = scale[:, None] * rays[rows, best]
        cost[out] = rr - gain[rows, best]
    magnitude = np.linalg.norm(f, axis=1)
    big = magnitude > max_force
    if np.any(big):
        # A direction nearly without moment needs a huge force to explain r (on links with
        # fewer than 3 informative joints): cap it, along its direction, with its cost there.
        e = f[big] / magnitude[big, None]
        Ge = np.sum(G[big] * e[:, None, :], axis=2)
        f[big] = max_force * e
        cost[big] = (
            rr - 2 * max_force * np.sum(b[big] * e, axis=1) + max_force**2 * np.sum(e * Ge, axis=1)
        )
    return f, np.sqrt(np.maximum(cost, 0.0))


@dataclasses.dataclass(frozen=True)
class ContactEstimate:
    """One estimate: the link (1-based, 0 for no contact), the point and force in world, the
    relative fit residual ‖r − Jcᵀf‖/‖r‖, and the candidate points that fit about as well."""

    link: int
    point_W: np.ndarray
    force_W: np.ndarray
    fit_residual: float
    candidates_W: np.ndarray  # (m, 3), the best first

    @property
    def spread_m(self) -> float:
        """The largest distance of a candidate from the best point [m]."""
        if len(self.candidates_W) == 0:
            return 0.0
        return float(np.max(np.linalg.norm(self.candidates_W - self.point_W, axis=1)))


NO_CONTACT = ContactEstimate(0, np.zeros(3), np.zeros(3), 0.0, np.zeros((0, 3)))


def estimate_on_links(
    r: np.ndarray,
    links: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    mu: float,
    tolerance: float,
    max_force: float = np.inf,
) -> ContactEstimate:
    """The best candidate over `links`, each (index, origin p_WL, R_WL, Jv, Jw, surface) with
    surface a LinkSurface; `tolerance` the relative residual within which a candidate fits
    'about as well' as the best one."""
    norm = float(np.linalg.norm(r))
    if norm == 0.0 or not links:
        return NO_CONTACT
    all_p, all_f, all_c, all_k = [], [], [], []
    for k, p_WL, R_WL, Jv, Jw, surface in links:
        if len(surface.points_B) == 0:
            continue
        d_W = surface.points_B @ R_WL.T
        G, b = normal_equations(r, Jv, Jw, d_W)
        inward = -(surface.normals_B @ R_WL.T)
        f, cost = fit_normal_equations(G, b, norm * norm, inward, mu, max_force)
        all_p.append(d_W + p_WL)
        all_f.append(f)
        all_c.append(cost / norm)
        all_k.append(np.full(len(cost), k))
    if not all_p:
        return NO_CONTACT
    p, f, c, k = (np.concatenate(a) for a in (all_p, all_f, all_c, all_k))
    best = int(np.argmin(c))
    near = np.flatnonzero(c <= c[best] + tolerance)
    near = near[np.argsort(c[near])]
    return ContactEstimate(int(k[best]), p[best], f[best], float(c[best]), p[near])


# ---------------------------------------------------------------- the system
class ContactEstimator(LeafSystem):
    """The contact link, point and force from the observer's residual r, at `period`.

    Detection: ‖r‖∞ above `threshold` starts a contact, below `release` × `threshold` ends it
    (hysteresis). Isolation: the last joint with |r_j| > `isolation_threshold`; the candidates
    are on that link, and on the links beyond it when none fits within `fit_tolerance` (a
    force whose line passes through the later joints' axes leaves their r_j zero too).

    .. pydrake_system::

        name: ContactEstimator
        input_ports:
        - external_torque_estimated
        - position_measured
        output_ports:
        - contact_estimated
        - contact_candidates_estimated

    `contact_estimated` is [in_contact, link (1-based, 0: none), point_W (3), force_W (3),
    fit_residual (relative), num_candidates, spread_m]; `contact_candidates_estimated` the
    candidate points that fit about as well as the best, (m, 3) in world.
    """

    def __init__(self, *, plant: MultibodyPlant, robot: str, config: ContactEstimationConfig):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._config = config
        self._surfaces = link_surfaces(robot, config.spacing)
        self._bodies = [plant.GetBodyByName(s.name) for s in self._surfaces]
        self.links = tuple(s.name for s in self._surfaces)  # link k is links[k - 1]
        nv = plant.num_velocities()
        self._threshold = float(config.threshold)
        self._isolation = float(config.isolation_threshold)
        self._r_input = self.DeclareVectorInputPort("external_torque_estimated", nv)
        self._q_input = self.DeclareVectorInputPort("position_measured", plant.num_positions())
        self._state = self.DeclareDiscreteState(SIZE)
        self._candidates = self.DeclareAbstractState(AbstractValue.Make(np.zeros((0, 3))))
        self.DeclareVectorOutputPort(
            "contact_estimated",
            SIZE,
            lambda context, out: out.SetFromVector(context.get_discrete_state(self._state).value()),
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )
        self.DeclareAbstractOutputPort(
            "contact_candidates_estimated",
            lambda: AbstractValue.Make(np.zeros((0, 3))),
            lambda context, out: out.set_value(
                context.get_abstract_state(self._candidates).get_value()
            ),
            prerequisites_of_calc={self.abstract_state_ticket(self._candidates)},
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)

    def estimate(self, r: np.ndarray, q: np.ndarray) -> ContactEstimate:
        """The estimate for residual r at configuration q (in contact assumed)."""
        k = isolate(r, self._isolation)
        if k == 0:
            return NO_CONTACT
        plant, ctx = self._plant, self._plant_context
        plant.SetPositions(ctx, q)
        world = plant.world_frame()

        def link(i):
            body = self._bodies[i]
            X = body.EvalPoseInWorld(ctx)
            J = plant.CalcJacobianSpatialVelocity(
                ctx, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3), world, world
            )
            return (i + 1, X.translation(), X.rotation().matrix(), J[3:], J[:3], self._surfaces[i])

        c = self._config
        fit = (c.friction, c.ambiguity_tolerance, c.max_force)
        best = estimate_on_links(r, [link(k - 1)], *fit)
        if best.fit_residual > c.fit_tolerance and k < len(self._bodies):
            beyond = estimate_on_links(r, [link(i) for i in range(k - 1, len(self._bodies))], *fit)
            if beyond.fit_residual < best.fit_residual:
                best = beyond
        return best

    def _update(self, context: Context, state) -> None:
        r = self._r_input.Eval(context)
        level = float(np.max(np.abs(r))) if r.size else 0.0
        was = context.get_discrete_state(self._state).value()[0] > 0.5
        on = level > self._threshold or (was and level > self._config.release * self._threshold)
        out = np.zeros(SIZE)
        candidates = np.zeros((0, 3))
        if on:
            e = self.estimate(r, self._q_input.Eval(context))
            out[:] = [
                1.0,
                e.link,
                *e.point_W,
                *e.force_W,
                e.fit_residual,
                len(e.candidates_W),
                e.spread_m,
            ]
            candidates = e.candidates_W
        state.get_mutable_discrete_state(self._state).set_value(out)
        state.get_mutable_abstract_state(self._candidates).set_value(candidates)
