"""The readable summary that ``missionopt solve`` prints."""

from __future__ import annotations

from .mission import MissionPlan


def _fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def summary_text(mission: MissionPlan, trace: bool = False) -> str:
    problem, allocation = mission.problem, mission.allocation
    est, planned = mission.estimated, mission.planned
    o = mission.options
    lines = [f"scenario {mission.scenario.name!r}: {problem.n_uavs} UAVs, "
             f"{problem.n_targets} targets",
             f"method: estimator {o.estimator}, allocator {o.allocator}, planner {o.planner}, "
             f"seed {o.seed}",
             f"status: {mission.status}" + ("" if mission.feasible else "  (INFEASIBLE)")]
    if trace and mission.result.rounds:
        from ..allocation.negotiation import format_rounds

        lines += ["", "negotiation rounds:", format_rounds(problem, mission.result.rounds)]
    lines += ["", "coalitions (member: estimated | planned arrival, s):"]
    for j, members in sorted(allocation.coalitions.items(),
                             key=lambda kv: (est.arrival_times.get(kv[0], 0.0), kv[0])):
        planned_row = mission.member_arrivals.get(j, {})
        cells = []
        for i in members:
            text = f"{problem.uav_ids[i]}: {_fmt(est.arrival_times.get(j), 2)}"
            if i in planned_row:
                text += f" | {planned_row[i]:.3f}"
            cells.append(text)
        spread = ""
        if j in mission.coalition_plans:
            spread = f"  spread {mission.coalition_plans[j].spread * 1000:.2f} ms"
        lines.append(f"  {problem.target_ids[j]}: " + ", ".join(cells) + spread)
    if allocation.unserved:
        lines.append("  unserved: " + ", ".join(problem.target_ids[j]
                                                 for j in allocation.unserved))
    lines += ["", "sequences:"]
    for i, seq in enumerate(allocation.sequences):
        route = " -> ".join(problem.target_ids[j] for j in seq) if seq else "(stays at base)"
        lines.append(f"  {problem.uav_ids[i]}: {route}")
    planned_utility = None if planned is None or mission.failed else planned.utility
    lines += ["", f"utility (Eq. 6): estimated {_fmt(mission.utility)}"
              + ("" if planned is None else f", planned {_fmt(planned_utility)}"),
              f"mission time: estimated {_fmt(est.mission_time, 2)} s"
              + ("" if planned is None else f", planned {_fmt(planned.mission_time, 2)} s")]
    if mission.result.bound is not None:
        lines.append(f"bound {_fmt(mission.result.bound)}, gap {_fmt(mission.gap, 6)}")
    comms = mission.result.info.get("comms")
    if comms is not None:
        lines.append(f"comms: {comms['messages_sent']} messages sent, "
                     f"{comms['messages_delivered']} delivered, {comms['bytes']} bytes, "
                     f"{comms['rounds']} rounds; consensus {comms['consensus_time']:.3f} s, "
                     f"decision {comms['decision_time']:.3f} s (simulated); "
                     f"{len(comms['conflicts'])} conflicts resolved")
        for target, why in comms["unallocated"].items():
            lines.append(f"  unallocated {target}: {why}")
    lines.append("runtime: " + ", ".join(f"{k} {v:.2f} s" for k, v in mission.timings.items()))
    if mission.follow_report is not None:
        from ..follow import follow_summary

        lines += ["", follow_summary(mission.follow_report)]
    for violation in mission.violations:
        lines.append(f"violation: {violation}")
    for warning in mission.warnings:
        lines.append(f"warning: {warning}")
    return "\n".join(lines)
