"""3-D replay in Meshcat: the robot, contact forces and the pushes as arrows.

Every run with an output folder records the scene and writes `replay.html`, Meshcat's
self-contained static export (the JavaScript is inline, it opens in any browser with no server).
`--meshcat` also shows the run live on a local server.
"""

import numpy as np
from pydrake.geometry import (
    Cylinder,
    Meshcat,
    MeshcatCone,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    StartMeshcat,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.systems.framework import Context, DiagramBuilder, EventStatus, LeafSystem

_MESHCAT: Meshcat | None = None
PUSH_PATH = "/pushes"
NEWTONS_PER_METRE = 50.0  # arrow length scale: 25 N → 0.5 m


def shared_meshcat() -> Meshcat:
    """One Meshcat server per process (localhost:7000, or the next free port)."""
    global _MESHCAT
    if _MESHCAT is None:
        _MESHCAT = StartMeshcat()
    return _MESHCAT


class PushArrows(LeafSystem):
    """Draws each active push as an arrow at its point on the body, length ∝ force.

    Publishes at the visualizer's rate; while Meshcat records, the arrows' poses and visibility
    are written into the recording, so replay.html shows them too.
    """

    def __init__(self, *, plant, pushes, meshcat: Meshcat, period: float = 1.0 / 32):
        super().__init__()
        self._plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._pushes = tuple(pushes)
        self._bodies = tuple(plant.GetBodyByName(p.body) for p in pushes)
        self._meshcat = meshcat
        self._state_input = self.DeclareVectorInputPort(
            "state", plant.num_positions() + plant.num_velocities()
        )
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        colour = Rgba(0.9, 0.1, 0.6, 1.0)
        for i, push in enumerate(self._pushes):
            length = np.linalg.norm(push.force) / NEWTONS_PER_METRE
            path = f"{PUSH_PATH}/push_{i}"
            # Arrow along +z of its frame, tip at the origin (the pushed point).
            meshcat.SetObject(f"{path}/shaft", Cylinder(0.008, max(length - 0.04, 0.01)), colour)
            meshcat.SetTransform(
                f"{path}/shaft", RigidTransform([0, 0, -0.04 - 0.5 * max(length - 0.04, 0.01)])
            )
            meshcat.SetObject(f"{path}/head", MeshcatCone(0.04, 0.02, 0.02), colour)
            meshcat.SetTransform(
                f"{path}/head", RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0, 0, 0.0])
            )
            meshcat.SetProperty(path, "visible", False)

    def _publish(self, context: Context) -> EventStatus:
        t = context.get_time()
        self._plant.SetPositionsAndVelocities(self._ctx, self._state_input.Eval(context))
        recording = t  # Meshcat ignores the time when it is not recording
        for i, (push, body) in enumerate(zip(self._pushes, self._bodies, strict=True)):
            path = f"{PUSH_PATH}/push_{i}"
            active = push.scale(t) > 0.0
            self._meshcat.SetProperty(path, "visible", active, recording)
            if not active:
                continue
            X_WB = body.EvalPoseInWorld(self._ctx)
            p = X_WB @ np.asarray(push.point, dtype=float)
            direction = np.asarray(push.force, dtype=float)
            direction = direction / np.linalg.norm(direction)
            # Rotate +z onto the force direction; the arrow points at the pushed point.
            R = RotationMatrix.MakeFromOneVector(direction, 2)
            self._meshcat.SetTransform(path, RigidTransform(R, p), recording)
        return EventStatus.Succeeded()


ESTIMATE_PATH = "/contact_estimated"


class EstimateArrow(LeafSystem):
    """Draws the contact estimator's force as an arrow (cyan) at its point, beside the true
    push's (magenta), while it reports a contact; length ∝ force, as the pushes' arrows.

    It reads a `contact_estimated` vector by its layout — [in_contact, link, point_W (3),
    force_W (3), …] (controller/contact.py) — so the world imports nothing of the controller.
    """

    def __init__(self, *, size: int, meshcat: Meshcat, period: float = 1.0 / 32):
        super().__init__()
        self._meshcat = meshcat
        self._input = self.DeclareVectorInputPort("contact_estimated", size)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        colour = Rgba(0.1, 0.8, 0.9, 1.0)
        # A unit shaft in a frame that is scaled along z: Meshcat records poses and
        # properties over time, not new shapes, so the length is the frame's scale.
        meshcat.SetObject(f"{ESTIMATE_PATH}/shaft/cylinder", Cylinder(0.008, 1.0), colour)
        meshcat.SetTransform(f"{ESTIMATE_PATH}/shaft/cylinder", RigidTransform([0, 0, -0.5]))
        meshcat.SetTransform(f"{ESTIMATE_PATH}/shaft", RigidTransform([0, 0, -0.04]))
        meshcat.SetObject(f"{ESTIMATE_PATH}/head", MeshcatCone(0.04, 0.02, 0.02), colour)
        meshcat.SetTransform(
            f"{ESTIMATE_PATH}/head", RigidTransform(RotationMatrix.MakeXRotation(np.pi))
        )
        meshcat.SetProperty(ESTIMATE_PATH, "visible", False)

    def _publish(self, context: Context) -> EventStatus:
        value = self._input.Eval(context)
        t = context.get_time()
        force = value[5:8]
        magnitude = float(np.linalg.norm(force))
        on = bool(value[0] > 0.5 and np.isfinite(magnitude) and magnitude > 1e-9)
        self._meshcat.SetProperty(ESTIMATE_PATH, "visible", on, t)
        if on:
            length = max(magnitude / NEWTONS_PER_METRE - 0.04, 0.01)
            self._meshcat.SetProperty(f"{ESTIMATE_PATH}/shaft", "scale", [1.0, 1.0, length], t)
            R = RotationMatrix.MakeFromOneVector(force / magnitude, 2)
            self._meshcat.SetTransform(ESTIMATE_PATH, RigidTransform(R, value[2:5]), t)
        return EventStatus.Succeeded()


def add_visualization(
    builder: DiagramBuilder, station, meshcat: Meshcat, contact_estimated=None
) -> dict:
    """Illustration geometry, contact forces and push arrows on `meshcat`, read from the
    exported ports of `station` (a SimulatedRobot in `builder`); with `contact_estimated` (the
    ContactEstimator's output port), the estimated force's arrow too."""
    query = station.GetOutputPort("query_object")
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, query, meshcat, MeshcatVisualizerParams(role=Role.kIllustration)
    )
    ContactVisualizer.AddToBuilder(
        builder,
        station.GetOutputPort("contact_results"),
        query,
        meshcat,
        ContactVisualizerParams(newtons_per_meter=NEWTONS_PER_METRE),
    )
    arrows = builder.AddNamedSystem(
        "push_arrows",
        PushArrows(plant=station.plant, pushes=station.pushes.pushes, meshcat=meshcat),
    )
    builder.Connect(station.GetOutputPort("state_true"), arrows.GetInputPort("state"))
    systems = {"visualizer": visualizer, "push_arrows": arrows}
    if contact_estimated is not None:
        estimate = builder.AddNamedSystem(
            "estimate_arrow", EstimateArrow(size=contact_estimated.size(), meshcat=meshcat)
        )
        builder.Connect(contact_estimated, estimate.GetInputPort("contact_estimated"))
        systems["estimate_arrow"] = estimate
    return systems
