"""Write sweeps/contact_campaign.yaml: random single pushes on links 3–7 of the LWR in Case III.

Each push is at a random point of the link's collision surface (sampled 3 mm apart, finer than
the estimator's 1 cm candidates, and never within 5 mm of another link's shapes at q_d, where a
hand cannot reach), with 10–40 N uniform over the 40° cone about the inward normal. Seeded:
the same file every time.

    python examples/contact_campaign.py
"""

from pathlib import Path

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from drake_prioctl.controller.contact import link_surfaces
from drake_prioctl.models import PAPER_Q, add_robot

LINKS = (3, 4, 5, 6, 7)
PER_LINK = 42
CONE = np.radians(40.0)
SEED = 18


def main() -> None:
    rng = np.random.default_rng(SEED)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    add_robot(plant, "lwr4plus")
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), PAPER_Q)
    plant_ctx = plant.GetMyContextFromRoot(context)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    surfaces = link_surfaces("lwr4plus", 0.003)
    lines = []
    for k in LINKS:
        s = surfaces[k - 1]
        body = plant.GetBodyByName(s.name)
        X = body.EvalPoseInWorld(plant_ctx)
        R = X.rotation().matrix()
        chosen = 0
        while chosen < PER_LINK:
            i = rng.integers(len(s.points_B))
            p_W = X @ s.points_B[i]
            near = query.ComputeSignedDistanceToPoint(p_W, 0.005)
            others = [
                d
                for d in near
                if plant.GetBodyFromFrameId(inspector.GetFrameId(d.id_G)).name() != s.name
            ]
            if others:  # inside or next to another link: not a place a hand can push
                continue
            inward = -(R @ s.normals_B[i])
            a = rng.normal(size=3)
            a -= (a @ inward) * inward
            a /= np.linalg.norm(a)
            th = np.arccos(rng.uniform(np.cos(CONE), 1.0))
            f = rng.uniform(10.0, 40.0) * (np.cos(th) * inward + np.sin(th) * a)
            point = np.round(s.points_B[i], 5).tolist()
            lines.append(f"    - [{s.name}, {point}, {np.round(f, 3).tolist()}]")
            chosen += 1
    text = "\n".join(
        [
            "# The contact campaign (issue 18): random single pushes on links 3-7 of the LWR",
            f"# in Case III, {PER_LINK} per link, by examples/contact_campaign.py (seed {SEED}):",
            "# a point of the link's collision surface, 10-40 N within 40 deg of the inward",
            "# normal.",
            "#   drake-prioctl sweep sweeps/contact_campaign.yaml --out out/contact_campaign",
            "scenario: contact_case3.yaml",
            "grid:",
            "  pushes[0].body, pushes[0].point, pushes[0].force:",
            *lines,
            "",
        ]
    )
    path = Path(__file__).resolve().parent.parent / "sweeps" / "contact_campaign.yaml"
    path.write_text(text)
    print(f"wrote {path}: {len(lines)} pushes")


if __name__ == "__main__":
    main()
