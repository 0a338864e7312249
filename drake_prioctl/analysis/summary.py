"""The summary a run prints: one line of the run, then a table of its tasks, limits and events."""

from drake_prioctl.analysis.comparison import DISPLAY_UNITS


def summary(metrics: dict) -> str:
    controller = metrics.get("controller", "prioritized")
    how = f"observer compensation {'on' if metrics['observer'] else 'off'}"
    lines = [
        f"{metrics['scenario']}: "
        + (how if controller == "prioritized" else f"controller {controller}")
        + ", "
        f"{metrics['duration_s']:.2f} s simulated in {metrics['wall_s']:.1f} s "
        f"(real-time factor {metrics['real_time_factor']:.2f}, "
        f"controller tick {metrics['controller_tick_us_median']:.0f} us median)",
        f"  {'task':<14}{'level':>6}{'peak':>12}{'peak in pushes':>16}{'rms':>12}",
    ]
    for t in metrics["tasks"]:
        scale, unit = DISPLAY_UNITS[t["units"]]
        lines.append(
            f"  {t['name']:<14}{t['level']:>6}{t['peak_error'] * scale:>9.3f} {unit:<3}"
            f"{t['peak_error_during_pushes'] * scale:>12.3f} {unit:<3}"
            f"{t['rms_error'] * scale:>8.3f} {unit}"
        )
    for t in metrics["tasks"]:
        if t["kind"] == "force":
            first, settle = t["time_to_first_contact_s"], t["force_settling_time_s"]
            lines.append(
                f"  {t['name']}: first contact at "
                + (f"{first:.2f} s" if first is not None else "never")
                + ", settled to 0.1 N "
                + (f"{settle:.2f} s after" if settle is not None else "not before the pushes")
            )
        if t["kind"] == "orientation":
            lines.append(f"  {t['name']}: min eta {t['min_eta']:.5f}")
    o, ns, a = metrics["observer_estimate"], metrics["nullspace"], metrics["priority_audit"]
    if o is not None:
        lines.append(
            f"  observer estimate error: peak {o['peak_error']:.3f} Nm, rms {o['rms_error']:.3f} "
            f"Nm (peak push torque {o['peak_true']:.2f} Nm)"
        )
    line = (
        f"  null space: peak deflection {ns['peak_joint_deflection']:.4f} rad, "
        f"final error {ns['final_joint_error']:.4f} rad from q_d"
    )
    if ns.get("per_push"):
        line += (
            f"; yields up to {ns['peak_push_yield']:.4f} rad in the pushes and is up to "
            f"{ns['largest_yield_after']:.4f} rad from its pre-push pose after them"
        )
    lines.append(line)
    if a is not None:
        lines.append(
            f"  priority audit: eq 13 residual {a['eq13_max_residual']:.1e}, "
            f"eq 14 residual {a['eq14_max_residual']:.1e}"
        )
    if metrics.get("limits"):
        lim, sing, safe = metrics["limits"], metrics["singularity"], metrics["safety"]
        kinds = [e["kind"] for e in safe["events"]]
        fallbacks = f"{kinds.count('engage')} fallbacks"
        if "singular_start" in kinds:  # the approach mode of a singular start is one too
            fallbacks += " and the approach from a singular start"
        lines.append(
            f"  safety: torque demand peak {lim['peak_demand_ratio']:.2f} and applied "
            f"{lim['peak_applied_ratio']:.2f} of the limits, {lim['saturated_fraction']:.1%} "
            f"of ticks limited; {len(sing['events'])} singular-level events; "
            f"{fallbacks} ({safe['fallback_s']:.2f} s in joint impedance)"
        )
        for w in sing.get("well_conditioned_error", []):
            scale = 1e3 if w["units"] == "m" else 1.0
            units = "mm" if w["units"] == "m" else w["units"]
            after = w["peak_after_approach"]
            pushed = w["approach_end_s"] < metrics["duration_s"]  # no pushes: the run's end
            parts = []
            if pushed and after is not None:
                parts.append(f"peak {after * scale:.3f} {units} from {w['approach_end_s']:g} s")
            if pushed:
                parts.append(f"{w['peak_during_pushes'] * scale:.3f} {units} in pushes")
            final = f"final {w['final'] * scale:.3g} {units}"
            held, dims = w.get("well_conditioned_directions_final"), w.get("level_directions")
            if held is not None and held < dims:  # a whole singular level's error is empty
                final += f" ({held} of its {dims} directions well-conditioned at the end)"
            parts.append(final)
            if w.get("settled_s") is not None:
                parts.append(
                    f"within {w['tolerance'] * scale:g} {units} from {w['settled_s']:.2f} s"
                )
            lines.append(
                f"  {w['task']} (level {w['level']}) along its well-conditioned directions: "
                + ", ".join(parts)
            )
    return "\n".join(lines)
