"""Print the cross-task tables of docs/RESULTS.md from docs/results/<task>/results.json.

.venv/bin/python scripts/results_overview.py pushing_xy pick_and_place_xy pick_and_place_6dof

prints the comparison table, then the FIRE loop's own figures per task (mean over seeds).
"""

import json
import sys
from pathlib import Path

from lerobot_fire.evaluation.aggregate import format_pct as pct


def _summary(task: str) -> dict:
    return json.loads((Path("docs/results") / task / "results.json").read_text())["summary"]


def main(tasks: list[str]) -> None:
    print(
        "| task | FIRE final, 100 ep/seed | BC on the initial demos, 200 ep/seed "
        "| BC on FIRE's final expert data | FIRE reaches 80 % / 95 % (seeds) "
        "| DAC at FIRE's budget | DAC final | AUC at 70 %: FIRE / ensemble / OR |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for s in map(_summary, tasks):
        bc = {row["snapshot"]: row for row in s["bc"]}
        reached = " / ".join(
            str(sum(v is not None for v in s["reach"][rate].values())) for rate in ("80%", "95%")
        )
        at_budget = [
            f"{d['at_fire_budget']['success_rate']:.0%} ({d['at_fire_budget'].get('eval_episodes')} ep)"
            for d in s["dac"].values()
            if d["at_fire_budget"]
        ]
        final = [
            f"{d['final']['success_rate']:.0%} ({d['final']['episodes']} ep) at "
            f"{d['env_steps']:,} steps, {d['stop_reason']}"
            for d in s["dac"].values()
            if d.get("final")
        ]
        auc = s["auc"].get("70%", {})
        aucs = " / ".join(
            f"{auc[k]['mean']:.2f}" if auc.get(k) else "–"
            for k in ("fire", "ensemble", "or_envelope")
        )
        print(
            f"| {s['task']} | {pct(s['final_success']['spread'])} | {pct(bc.get('demos', {}).get('bc'))} "
            f"| {pct(bc.get('100%', {}).get('bc'))} | {reached} of {len(s['fire_seeds'])} "
            f"| {', '.join(at_budget) or '–'} | {', '.join(final) or '–'} | {aucs} |"
        )


def loop_table(tasks: list[str]) -> None:
    """The loop's cost and outcome per task: what issue 4 asks to report."""
    print(
        "| task | final policy, 100 held-out ep (per seed) | env steps | expert samples "
        "(loop + demos) | queries | true / false positives | false negatives "
        "| correction steps | wall per run |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for s in map(_summary, tasks):
        t = {k: v["mean"] for k, v in s["run_totals"].items()}
        per_seed = ", ".join(f"{v:.0%}" for v in s["final_success"]["per_seed"].values())
        minutes = s["wall_s"]["fire_run"]["mean"] / 60
        print(
            f"| {s['task']} | {pct(s['final_success']['spread'])} ({per_seed}) "
            f"| {t['env_steps']:,.0f} | {t['expert_samples']:,.0f} + {t['demo_samples']:,.0f} "
            f"| {t['queries']:.0f} | {t['true_positives']:.0f} / {t['false_positives']:.0f} "
            f"| {t['false_negatives']:.0f} | {t['correction_steps']:.0f} | {minutes:.0f} min |"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
    print()
    loop_table(sys.argv[1:])
