"""The comparison of a ``lerobot-fire-reproduce`` directory: tables (markdown, JSON) and plots.

Reads what the parts wrote (``fire/seed<k>/summary.json``, ``fire/seed<k>/eval/summary.json``,
``dac/seed<k>/{metrics.jsonl,summary.json}``, ``jobs.json``) and nothing else, so it can be
re-run at any time, also on a partly finished directory (missing parts are left out).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np

THRESHOLDS = (0.8, 0.95)


def _read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _seed_dirs(root: Path) -> list[tuple[int, Path]]:
    found = []
    for d in root.glob("seed*"):
        m = re.fullmatch(r"seed(\d+)", d.name)
        if m and d.is_dir():
            found.append((int(m.group(1)), d))
    return sorted(found)


def spread(values: list[float]) -> dict | None:
    """Mean, sample standard deviation, min and max (None when there are no values)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return None
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def first_reaching(curve: list[dict], threshold: float) -> dict | None:
    """The first evaluated point (by env steps) whose success is at least ``threshold``."""
    for point in sorted(curve, key=lambda p: p["env_steps"]):
        if point["success_rate"] >= threshold:
            return point
    return None


def dac_curve(dac_dir: Path) -> list[dict]:
    path = dac_dir / "metrics.jsonl"
    if not path.exists():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if "success_rate" in r and "env_steps" in r]


def success_at(curve: list[dict], env_steps: int) -> dict | None:
    """The last evaluation at or before ``env_steps`` env steps."""
    before = [p for p in curve if p["env_steps"] <= env_steps]
    return max(before, key=lambda p: p["env_steps"]) if before else None


def eval_wall_s(eval_dir: Path) -> float | None:
    """Seconds the evaluation took, summed over its snapshots and BC runs (robust to re-runs)."""
    parts = [*eval_dir.glob("snapshots/*/result.json"), *eval_dir.glob("bc/*/result.json")]
    walls = [json.loads(p.read_text()).get("wall_s") for p in parts]
    walls = [w for w in walls if w is not None]
    return round(sum(walls), 1) if walls else None


def collect(out: Path) -> dict:
    """Everything the tables and plots need, as one JSON-serializable dict."""
    jobs = _read(out / "jobs.json") or {}
    fire = {}
    for seed, d in _seed_dirs(out / "fire"):
        summary = _read(d / "summary.json")
        if not summary or "report" not in summary:
            continue
        ev = _read(d / "eval" / "summary.json") or {}
        mean_d = _read(d / "eval" / "mean_d.json")
        fire[seed] = {
            "run": {k: v for k, v in summary.items() if k not in ("human",)},
            "lookahead_steps": summary.get("human", {}).get("lookahead_steps"),
            "curve": ev.get("curve", []),
            "auc": {k: v for k, v in ev.get("auc", {}).items() if k in ev.get("roc_snapshots", [])},
            "bc": ev.get("bc", []),
            "mean_d": (
                {k: mean_d[k]["overall_mean"] for k in ("success", "failure")}
                | {
                    "episodes": {k: mean_d[k]["episodes"] for k in ("success", "failure")},
                    "snapshot": mean_d["snapshot"]["name"],
                }
                if mean_d
                else None
            ),
            "eval_dir": str(d / "eval") if ev else None,
            "wall_s": {
                "run": summary.get("wall_s"),
                "eval": eval_wall_s(d / "eval"),
            },
        }
    dac = {}
    for seed, d in _seed_dirs(out / "dac"):
        summary = _read(d / "summary.json")
        curve = dac_curve(d)
        if summary is None and not curve:
            continue
        dac[seed] = {
            "curve": curve,
            "summary": summary,
            "wall_s": (summary or {}).get("wall_s")
            or (jobs.get(f"dac/seed{seed}") or {}).get("wall_s")
            or (curve[-1].get("wall_s") if curve else None),
        }
    return {"output_dir": str(out), "fire": fire, "dac": dac}


def summarize(data: dict) -> dict:
    """The comparison's numbers, per task: the tables of results.md."""
    fire, dac = data["fire"], data["dac"]
    task = next((f["run"]["task"] for f in fire.values()), None)
    budget = max((f["run"]["env_steps"] for f in fire.values()), default=None)
    out: dict = {"task": task, "fire_seeds": sorted(fire), "dac_seeds": sorted(dac)}
    out["final_success"] = {
        "per_seed": {s: f["run"].get("eval", {}).get("success_rate") for s, f in fire.items()},
        "episodes": next((f["run"].get("eval", {}).get("episodes") for f in fire.values()), None),
    }
    out["final_success"]["spread"] = spread(list(out["final_success"]["per_seed"].values()))
    for key in ("env_steps", "expert_samples", "demo_samples", "queries", "true_positives",
                "false_positives", "false_negatives", "correction_steps"):  # fmt: skip
        out.setdefault("run_totals", {})[key] = spread([f["run"].get(key) for f in fire.values()])
    out["reach"] = {}
    for thr in THRESHOLDS:
        per_seed = {}
        for s, f in fire.items():
            p = first_reaching(f["curve"], thr)
            per_seed[s] = (
                {"env_steps": p["env_steps"], "expert_samples": p["expert_samples"]} if p else None
            )
        out["reach"][f"{thr:.0%}"] = per_seed
    # BC on equal data, matched by snapshot label across seeds.
    labels: list[str] = []
    for f in fire.values():
        for row in f["bc"]:
            if row["snapshot"] not in labels:
                labels.append(row["snapshot"])
    out["bc"] = []
    for label in labels:
        rows = [r for f in fire.values() for r in f["bc"] if r["snapshot"] == label]
        out["bc"].append(
            {
                "snapshot": label,
                "expert_samples": spread([r["expert_samples"] for r in rows]),
                "fire": spread([r["fire_success_rate"] for r in rows]),
                "bc": spread([r["bc_success_rate"] for r in rows]),
            }
        )
    out["auc"] = {}
    for f in fire.values():
        for label, aucs in f["auc"].items():
            for name, value in aucs.items():
                out["auc"].setdefault(label, {}).setdefault(name, []).append(value)
    out["auc"] = {k: {n: spread(v) for n, v in d.items()} for k, d in out["auc"].items()}
    out["mean_d"] = {s: f["mean_d"] for s, f in fire.items() if f["mean_d"]}
    out["dac"] = {}
    for s, d in dac.items():
        curve, summary = d["curve"], d["summary"] or {}
        at_budget = success_at(curve, budget) if budget else None
        out["dac"][s] = {
            "at_fire_budget": at_budget,
            "final": (
                {
                    "success_rate": summary["final_success_rate"],
                    "episodes": summary["final_eval_episodes"],
                    "env_steps": summary["env_steps"],
                }
                if summary.get("final_success_rate") is not None
                else (
                    {
                        "success_rate": curve[-1]["success_rate"],
                        "episodes": curve[-1].get("eval_episodes"),
                        "env_steps": curve[-1]["env_steps"],
                    }
                    if curve
                    else None
                )
            ),
            "env_steps": summary.get("env_steps") or (curve[-1]["env_steps"] if curve else None),
            "stop_reason": summary.get("stop_reason") or "not finished (resumable)",
            "reach": {
                f"{thr:.0%}": (lambda p: p and p["env_steps"])(first_reaching(curve, thr))
                for thr in THRESHOLDS
            },
            "wall_s": d["wall_s"],
        }
    out["wall_s"] = {
        "fire_run": spread([f["wall_s"]["run"] for f in fire.values()]),
        "fire_eval": spread([f["wall_s"]["eval"] for f in fire.values()]),
        "dac": spread([d["wall_s"] for d in dac.values()]),
    }
    out["fire_budget_env_steps"] = budget
    return out


# -- plots ----------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mean_curve(
    curves: list[list[tuple[float, float]]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Point-wise mean / min / max of equally long curves (same snapshots, different seeds)."""
    n = min(len(c) for c in curves)
    xs = np.array([[c[i][0] for i in range(n)] for c in curves], dtype=float)
    ys = np.array([[c[i][1] for i in range(n)] for c in curves], dtype=float)
    return xs.mean(0), ys.mean(0), ys.min(0), ys.max(0)


def save_success_plot(fig, ax, path: Path, xlabel: str, title: str) -> Path:
    """The axes, legend and file of every success-rate plot (eval, reproduce)."""
    plt = _pyplot()
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate, no intervention")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_expert_samples(data: dict, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for key, style, name, color in (
        ("fire_success_rate", "o-", "FIRE", "C0"),
        ("bc_success_rate", "s--", "BC, equal demo data", "C1"),
    ):
        curves = []
        for f in data["fire"].values():
            rows = sorted(
                (r for r in f["bc"] if r[key] is not None), key=lambda r: r["expert_samples"]
            )
            curve = [(r["expert_samples"], r[key]) for r in rows]
            if curve:
                curves.append(curve)
                ax.plot(*zip(*curve, strict=True), style, color=color, alpha=0.25, lw=0.8, ms=3)
        if curves:
            x, y, lo, hi = _mean_curve(curves)
            ax.plot(x, y, style, color=color, label=f"{name}, mean of {len(curves)} seeds")
            ax.fill_between(x, lo, hi, color=color, alpha=0.12)
    return save_success_plot(fig, ax, path, "expert (s, a) samples, demos included", title)


def plot_env_steps(data: dict, path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    curves = []
    for f in data["fire"].values():
        curve = [
            (p["env_steps"], p["success_rate"])
            for p in sorted(f["curve"], key=lambda p: p["env_steps"])
        ]
        if curve:
            curves.append(curve)
            ax.plot(*zip(*curve, strict=True), "o-", color="C0", alpha=0.25, lw=0.8, ms=3)
    if curves:
        x, y, lo, hi = _mean_curve(curves)
        ax.plot(x, y, "o-", color="C0", label=f"FIRE, mean of {len(curves)} seeds")
        ax.fill_between(x, lo, hi, color="C0", alpha=0.12)
    for i, (seed, d) in enumerate(sorted(data["dac"].items())):
        if d["curve"]:
            pts = [(p["env_steps"], p["success_rate"]) for p in d["curve"]]
            ax.plot(*zip(*pts, strict=True), ".-", color="C2", alpha=1.0 if i == 0 else 0.5,
                    label=f"DAC, seed {seed}")  # fmt: skip
    demo_bc = [
        r["bc_success_rate"]
        for f in data["fire"].values()
        for r in f["bc"]
        if r["snapshot"] == "demos"
    ]
    if demo_bc:
        ax.axhline(
            np.mean(demo_bc),
            ls="--",
            color="C1",
            label=f"BC on the initial demos ({len(demo_bc)} seeds)",
        )
        ax.axhspan(min(demo_bc), max(demo_bc), color="C1", alpha=0.1)
    ax.set_xlim(left=0)
    return save_success_plot(fig, ax, path, "env steps", title)


# -- markdown -------------------------------------------------------------------------------------
def format_pct(s: dict | None) -> str:
    if not s:
        return "–"
    if s["n"] == 1 or s["min"] == s["max"]:
        return f"{s['mean']:.0%}"
    return f"{s['mean']:.0%} ± {s['std']:.0%} ({s['min']:.0%}–{s['max']:.0%})"


def _num(s: dict | None, digits: int = 0) -> str:
    if not s:
        return "–"
    fmt = f"{{:,.{digits}f}}"
    if s["n"] == 1 or s["min"] == s["max"]:
        return fmt.format(s["mean"])
    return f"{fmt.format(s['mean'])} ({fmt.format(s['min'])}–{fmt.format(s['max'])})"


def markdown(summary: dict) -> str:
    s = summary
    lines = [f"# {s['task']}: FIRE, BC and DAC", ""]
    fs = s["final_success"]
    lines += [
        f"FIRE seeds {s['fire_seeds']}, DAC seeds {s['dac_seeds']}. Mean ± sample std (min–max) across seeds.",
        "",
        "Made by `lerobot-fire-reproduce`; the command line (with its seed), return code and wall "
        "time of every part it ran are in `jobs.json` beside this file.",
        "",
        "| | |",
        "|---|---|",
        f"| FIRE final policy, held-out success ({fs['episodes']} episodes per seed) | {format_pct(fs['spread'])} |",
        "| per seed | "
        + ", ".join(f"{k}: {v:.0%}" for k, v in fs["per_seed"].items() if v is not None)
        + " |",
    ]
    names = {
        "env_steps": "env steps",
        "demo_samples": "expert samples: demonstrations",
        "expert_samples": "expert samples: in the loop",
        "queries": "queries",
        "true_positives": "true positives",
        "false_positives": "false positives",
        "false_negatives": "false negatives",
        "correction_steps": "correction steps",
    }
    lines += [f"| {names[k]} | {_num(v)} |" for k, v in s["run_totals"].items()]
    lines += ["", "## Env steps and expert samples to reach a success rate", ""]
    lines += ["The first snapshot whose held-out success reaches the rate.", ""]
    lines += [
        "| seed | " + " | ".join(f"{t}: env steps / expert samples" for t in s["reach"]) + " |"
    ]
    lines += ["|---" * (1 + len(s["reach"])) + "|"]
    for seed in s["fire_seeds"]:
        cells = []
        for per_seed in s["reach"].values():
            p = per_seed.get(seed)
            cells.append(f"{p['env_steps']:,} / {p['expert_samples']:,}" if p else "not reached")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    if s["bc"]:
        lines += ["", "## FIRE against BC on equal data", ""]
        lines += ["| snapshot | expert samples | FIRE | BC, equal demo data |", "|---|---|---|---|"]
        for row in s["bc"]:
            label = "initial demos only" if row["snapshot"] == "demos" else row["snapshot"]
            lines.append(
                f"| {label} | {_num(row['expert_samples'])} | {format_pct(row['fire'])} | {format_pct(row['bc'])} |"
            )
    if s["dac"]:
        lines += ["", "## DAC", ""]
        lines += [
            "| seed | at FIRE's budget | final | env steps | stop | reaches 80 % at | wall |",
            "|---|---|---|---|---|---|---|",
        ]
        for seed, d in s["dac"].items():
            at, rate = d["at_fire_budget"], (d["final"] or {}).get("success_rate")
            reach = d["reach"]["80%"]
            final_episodes = (d["final"] or {}).get("episodes") or (d["final"] or {}).get(
                "eval_episodes"
            )
            cells = [
                str(seed),
                f"{at['success_rate']:.0%} at {at['env_steps']:,} ({at.get('eval_episodes', '?')} ep)"
                if at
                else "–",
                f"{rate:.0%} ({final_episodes} ep)" if rate is not None else "–",
                f"{d['env_steps']:,}" if d["env_steps"] else "–",
                d["stop_reason"] or "–",
                f"{reach:,}" if reach else "not reached",
                _minutes(d["wall_s"]),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    if s["auc"]:
        lines += ["", "## Failure prediction: AUC per snapshot", ""]
        lines += [
            "| snapshot | FIRE (D over beta) | ensemble doubt | FIRE OR ensemble (envelope) | OR, fixed beta |",
            "|---|---|---|---|---|",
        ]
        for label, d in s["auc"].items():
            cells = [_auc(d.get(k)) for k in ("fire", "ensemble", "or_envelope", "or_fixed_beta")]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if s["mean_d"]:
        lines += ["", "## Mean D over episodes (snapshot nearest 70 %)", ""]
        lines += ["| seed | successful episodes | failed episodes |", "|---|---|---|"]
        for seed, m in s["mean_d"].items():
            ep = m["episodes"]
            lines.append(
                f"| {seed} | {_d(m['success'])} ({ep['success']} ep) | {_d(m['failure'])} ({ep['failure']} ep) |"
            )
    w = s["wall_s"]
    lines += ["", "## Wall time", "", "| part | minutes |", "|---|---|"]
    lines += [f"| FIRE run (loop + held-out eval), per seed | {_num(_scale(w['fire_run']), 1)} |"]
    lines += [
        f"| evaluation (snapshots, ensemble, BC), per seed | {_num(_scale(w['fire_eval']), 1)} |"
    ]
    lines += [f"| DAC, per seed | {_num(_scale(w['dac']), 1)} |", ""]
    return "\n".join(lines)


def _auc(s: dict | None) -> str:
    if not s:
        return "–"
    return f"{s['mean']:.2f}" if s["n"] == 1 else f"{s['mean']:.2f} ({s['min']:.2f}–{s['max']:.2f})"


def _d(x: float | None) -> str:
    return "–" if x is None else f"{x:.2f}"


def _minutes(x: float | None) -> str:
    return "–" if x is None else f"{x / 60:.1f} min"


def _scale(s: dict | None) -> dict | None:
    if not s:
        return None
    return {k: (v / 60 if k != "n" else v) for k, v in s.items()}


def aggregate(out: Path) -> dict:
    """Write results.json, results.md and the plots into ``out``; return their paths."""
    out = Path(out)
    data = collect(out)
    if not data["fire"]:
        raise FileNotFoundError(f"{out}/fire holds no finished FIRE run; nothing to aggregate.")
    summary = summarize(data)
    title = summary["task"]
    plots = [
        plot_expert_samples(data, out / "success_vs_expert_samples.png", title),
        plot_env_steps(data, out / "success_vs_env_steps.png", title),
    ]
    for f in data["fire"].values():  # ROC and mean D of the first seed with an ensemble
        if f["eval_dir"] and f["auc"]:
            for name in ("roc.png", "mean_d.png"):
                if (Path(f["eval_dir"]) / name).exists():
                    shutil.copy(Path(f["eval_dir"]) / name, out / name)
                    plots.append(out / name)
            break
    md = markdown(summary)
    (out / "results.md").write_text(md)
    (out / "results.json").write_text(
        json.dumps({"summary": summary, "data": data}, indent=2, default=str)
    )
    return {
        "markdown": str(out / "results.md"),
        "json": str(out / "results.json"),
        "plots": [str(p) for p in plots],
        "summary": summary,
    }
