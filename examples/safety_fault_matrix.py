"""Print the single-fault matrix: each injected fault, its deadline and the measured reaction time."""

import math

from forcectl.safety.injection import single_fault_matrix

SEED = 0  # seed of the simulated sensors and robot


def main() -> None:
    results = single_fault_matrix(seed=SEED)
    header = f"{'fault':38s} {'safe state':10s} {'deadline':>9s} {'reaction':>9s}  {'fault signal':12s} result"
    print(header)
    print("-" * len(header))
    for r in results:
        sc = r.scenario
        state = {"fault": "FAULT", "hold": "zero dq", "ride": "ride"}[sc.expect]
        deadline = "-" if math.isnan(sc.deadline_s) else f"{sc.deadline_s * 1e3:.0f} ms"
        reaction = "-" if math.isnan(r.reaction_s) else f"{r.reaction_s * 1e3:.1f} ms"
        signal = r.fault.signal if r.fault is not None else ""
        verdict = "ok" if r.ok else f"FAILED {r.violations[:1]} {r.stale_motion[:1]}"
        print(f"{sc.name:38s} {state:10s} {deadline:>9s} {reaction:>9s}  {signal:12s} {verdict}")
    worst = max(r.max_tip_speed for r in results)
    print(
        f"\nlimit violations on any tick: {sum(len(r.violations) for r in results)}; "
        f"motion on stale data: {sum(len(r.stale_motion) for r in results)}; "
        f"largest tool-tip speed {worst * 1e3:.1f} mm/s (cap 50 mm/s)"
    )


if __name__ == "__main__":
    main()
