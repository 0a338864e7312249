"""The contact estimator against the pushes' ground truth: `contact_estimation` in metrics.json.

An event is an interval where the estimator reports a contact. Its values are the medians over
its plateau: the ticks where the push it overlaps most is at full strength, from 0.05 s after
the plateau starts (the observer's r settles in a few 1/K_obs) — or over the whole event when
no push is at full strength in it. The truth is that push's body, its point in world at the
plateau's middle (the world plant at the logged q) and its force.
"""

import numpy as np

SETTLE_S = 0.05  # [s] after a push's plateau starts, before its values count
CONTAINS_M = 0.02  # [m] a candidate this near the true point "contains" it


def _intervals(flags: np.ndarray) -> list[tuple[int, int]]:
    edges = np.diff(np.r_[0, flags.astype(int), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def link_names(plant_links: tuple[str, ...], index: int) -> str | None:
    return plant_links[index - 1] if 1 <= index <= len(plant_links) else None


def _true_point(plant, q: np.ndarray, body: str, point) -> np.ndarray:
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X = plant.GetBodyByName(body).EvalPoseInWorld(context)
    return X @ np.asarray(point, dtype=float)


def contact_events(
    t: np.ndarray,
    estimate: np.ndarray,
    candidates: list[tuple[float, np.ndarray]],
    q: np.ndarray,
    pushes,
    plant,
    links: tuple[str, ...],
) -> list[dict]:
    """One dict per detected contact (see docs/metrics.md), with the truth of the push it
    overlaps most (None without one)."""
    events = []
    for i0, i1 in _intervals(estimate[:, 0] > 0.5):
        start, end = float(t[i0]), float(t[i1 - 1])
        overlap = [(min(end, p.end) - max(start, p.start), p) for p in pushes]
        overlap = [(o, p) for o, p in overlap if o > 0]
        push = max(overlap, key=lambda op: op[0])[1] if overlap else None
        window = np.arange(i0, i1)
        if push is not None:
            plateau = (t >= push.start + push.ramp + SETTLE_S) & (t <= push.end - push.ramp)
            w = window[plateau[window]]
            window = w if w.size else window
        values = estimate[window]
        link_index = int(np.bincount(values[:, 1].astype(int)).argmax())
        mid = float(t[window[len(window) // 2]])
        cands = [c for tc, c in candidates if t[window[0]] <= tc <= t[window[-1]]]
        cand = min(candidates, key=lambda tc: abs(tc[0] - mid))[1] if candidates else None
        if cands:
            cand = cands[len(cands) // 2]
        point = np.median(values[:, 2:5], axis=0)
        event = {
            "start": start,
            "end": end,
            "link": link_names(links, link_index),
            "point_W": point.tolist(),
            "force_W": np.median(values[:, 5:8], axis=0).tolist(),
            "fit_residual": float(np.median(values[:, 8])),
            "spread_m": float(np.median(values[:, 10])),
            "ambiguous": bool(np.median(values[:, 10]) > CONTAINS_M),
            "pushes_overlapping": len(overlap),
        }
        if event["ambiguous"] and cand is not None:
            event["candidates_W"] = np.round(cand, 4).tolist()
        if push is not None:
            p_true = _true_point(plant, q[window[len(window) // 2]], push.body, push.point)
            f_true = np.asarray(push.force, dtype=float)
            event.update(
                true_link=push.body,
                true_point_W=p_true.tolist(),
                true_force_W=f_true.tolist(),
                point_error_m=float(np.linalg.norm(point - p_true)),
                force_error_rel=float(
                    np.linalg.norm(np.asarray(event["force_W"]) - f_true) / np.linalg.norm(f_true)
                ),
            )
            pts = np.asarray(event.get("candidates_W", [event["point_W"]]))
            event["truth_in_candidates"] = bool(
                np.min(np.linalg.norm(pts - p_true, axis=1)) <= CONTAINS_M
            )
        events.append(event)
    return events


def per_push(events: list[dict], pushes, t_end: float = np.inf) -> list[dict]:
    """For each push that reached full strength by `t_end` (the run's end), the event whose
    truth it is (the longest one), or a miss."""
    rows = []
    for push in pushes:
        if push.start + push.ramp > t_end:
            continue
        mine = [
            e
            for e in events
            if e.get("true_link") == push.body and e["start"] < push.end and e["end"] > push.start
        ]
        if mine:
            rows.append(max(mine, key=lambda e: e["end"] - e["start"]))
        else:
            rows.append({"true_link": push.body, "link": None, "missed": True})
    return rows


def summary_by_link(rows: list[dict]) -> dict:
    """Per true link: pushes, isolation_rate, point_error_m_median/p90, force_error_rel_median,
    ambiguous_fraction and truth_in_candidates_rate (rows: per_push's, or a sweep's)."""
    out = {}
    for link in sorted({r["true_link"] for r in rows}):
        mine = [r for r in rows if r["true_link"] == link]
        found = [r for r in mine if not r.get("missed")]
        point = [r["point_error_m"] for r in found]
        force = [r["force_error_rel"] for r in found]
        out[link] = {
            "pushes": len(mine),
            "isolation_rate": float(np.mean([r.get("link") == link for r in mine])),
            "point_error_m_median": float(np.median(point)) if point else None,
            "point_error_m_p90": float(np.percentile(point, 90)) if point else None,
            "force_error_rel_median": float(np.median(force)) if force else None,
            "ambiguous_fraction": float(np.mean([bool(r.get("ambiguous")) for r in mine])),
            "truth_in_candidates_rate": float(
                np.mean([bool(r.get("truth_in_candidates")) for r in mine])
            ),
        }
    return out


def contact_metrics(built, log: dict, candidates) -> dict | None:
    """`contact_estimation` of metrics.json: events and the summary by link; None when off."""
    if "contact_estimate" not in log or not log["t"].size:
        return None
    pushes = built.station.pushes.pushes
    links = built.systems["contact_estimator"].links
    events = contact_events(
        log["t"], log["contact_estimate"], candidates, log["q"], pushes, built.plant, links
    )
    rows = per_push(events, pushes, float(log["t"][-1]))
    return {"events": events, "by_link": summary_by_link(rows)}


def contact_figure(events: list[dict]):
    """contact_forces.png: per detected contact, the estimated force's world components beside
    the true push's, with the link found and the true one in the label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(events)), 3.2), layout="constrained")
    width = 0.13
    for i, e in enumerate(events):
        for j in range(3):
            x = i + (j - 1) * 2.2 * width
            ax.bar(x - width / 2, e["force_W"][j], width, color=f"C{j}")
            if "true_force_W" in e:
                ax.bar(
                    x + width / 2,
                    e["true_force_W"][j],
                    width,
                    color=f"C{j}",
                    alpha=0.35,
                    hatch="//",
                )
    labels = [
        f"{e['start']:.1f} s\n{(e['link'] or '-').replace('_link', '')}"
        f" ({(e.get('true_link') or '-').replace('_link', '')})"
        for e in events
    ]
    ax.set_xticks(range(len(events)), labels, fontsize=8)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("force [N]")
    ax.set_title("estimated (solid) and true (hatched) force, x y z; link found (true)", fontsize=9)
    return fig
