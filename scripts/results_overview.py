"""Print the cross-task overview table of docs/RESULTS.md from docs/results/<task>/results.json.

.venv/bin/python scripts/results_overview.py pushing_xy pick_and_place_xy pick_and_place_6dof
"""

import json
import sys
from pathlib import Path

from lerobot_fire.evaluation.aggregate import format_pct as pct


def main(tasks: list[str]) -> None:
    print(
        "| task | FIRE final, 100 ep/seed | BC on the initial demos, 200 ep/seed "
        "| BC on FIRE's final expert data | FIRE reaches 80 % / 95 % (seeds) "
        "| DAC at FIRE's budget | DAC final | AUC at 70 %: FIRE / ensemble / OR |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for task in tasks:
        s = json.loads((Path("docs/results") / task / "results.json").read_text())["summary"]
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


if __name__ == "__main__":
    main(sys.argv[1:])
