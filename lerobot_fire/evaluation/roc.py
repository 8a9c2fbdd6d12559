"""Failure prediction as per-episode binary classification (FIRE.md, evaluation 3 and 4).

Protocol. A fixed policy (actor) and discriminator run ``N`` seeded episodes to the end
with no intervention: an episode ends at success, at termination or at the horizon. Every
step records D(s_t, pi(s_t)) (the score the loop's predictor sees: the actor's tanh output
before the env-side clip) and, with an ensemble, its doubt d(s_t).

Labels. Positive = a failed episode. A predictor *fires* on an episode if it predicts a
failure at any step; TP = failed and fired, FN = failed and silent, FP = successful and
fired, TN = successful and silent. TPR = TP / (TP + FN), FPR = FP / (FP + TN).

Operating points.

* FIRE, over beta (threshold on D fixed, default 0.5): it fires iff some run of ``beta``
  consecutive steps has D < threshold, i.e. iff the episode's longest run of low D is
  >= beta (``first_prediction_step`` fires at the first such step; resetting after a
  prediction does not change *whether* it fires). beta = 1, 2, ..., longest run + 1.
* Ensemble, over the doubt threshold tau: it fires iff doubt > tau at some step, i.e. iff
  the episode's maximum doubt > tau. tau = -inf and every distinct maximum doubt.
* FIRE OR ensemble: it fires iff either fires. Two parameters, so the points are the
  joint grid (every beta above, plus "FIRE off") x (every tau above, plus "ensemble
  off"); its ROC curve is the grid's *upper-left envelope* (the points no other point
  beats on both TPR and FPR, joined by straight lines). The grid contains each single
  predictor's curve (one of the two switched off), so the envelope's AUC is >= both by
  construction; for a like-for-like view we also report ``fixed_beta``: beta fixed at the
  checkpoint's (adapted) beta and tau swept. That curve starts at FIRE alone at that beta
  (tau off), so below FIRE's FPR it is only the closing straight line to (0, 0).

AUC. Each curve is closed with the trivial points (0, 0) (never fire) and (1, 1) (always
fire) and integrated with ``sklearn.metrics.auc`` (trapezoids). For FIRE this equals
``roc_auc_score(labels, longest_low_run)``, for the ensemble
``roc_auc_score(labels, max_doubt)``; a test checks both. With only one class among the
episodes the AUC is undefined and reported as None.

Everything returned is strict JSON (plain lists, floats, ints, None); an infinite
parameter is written as the string "inf" / "-inf" ("inf" = that predictor switched off).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_fire.failure.predictor import first_prediction_step


@dataclass
class EpisodeTrace:
    """One evaluation episode: per-step D (and doubt) and whether it succeeded."""

    seed: int
    success: bool
    d: list[float]
    doubt: list[float] | None = None

    @property
    def failed(self) -> bool:
        return not self.success

    @property
    def steps(self) -> int:
        return len(self.d)


# -- rollouts ----------------------------------------------------------------------------------
@torch.no_grad()
def rollout_traces(
    env,
    policy,
    normalization,
    seeds: Iterable[int],
    ensemble=None,
    progress: bool = True,
    desc: str = "roc episodes",
) -> list[EpisodeTrace]:
    """Run ``policy``'s actor on one episode per seed, no intervention, recording D (and doubt).

    ``policy`` is a FirePolicy (``actor_action``, ``discriminator_logits``), ``normalization``
    a ``lerobot_fire.loop.normalization.Normalization`` with the run's stats, ``ensemble``
    (optional) anything with ``doubt(states) -> (B,)`` on normalized states, such as
    ``lerobot_fire.baselines.ensemble.BCEnsemble``. The env action is the actor's,
    unnormalized and clipped to [-1, 1], as in the loop.
    """
    horizon = env.spec.max_episode_steps if env.spec else env.unwrapped.task.horizon
    policy.eval()
    traces = []
    for seed in tqdm(list(seeds), desc=desc, unit="ep", disable=not progress):
        obs, info = env.reset(seed=seed)
        policy.reset()
        success = bool(info["is_success"])
        d_values: list[float] = []
        doubts: list[float] | None = [] if ensemble is not None else None
        for _ in range(horizon):
            if success:
                break
            s = torch.from_numpy(normalization.state(obs)).unsqueeze(0)
            a = policy.actor_action(s)
            d_values.append(float(torch.sigmoid(policy.discriminator_logits(s, a))[0]))
            if doubts is not None:
                doubts.append(float(ensemble.doubt(s)[0]))
            action = np.clip(normalization.unnormalize_action(a[0]), -1.0, 1.0)
            obs, _, terminated, truncated, info = env.step(action)
            success = bool(info["is_success"])
            if terminated or truncated:
                break
        traces.append(EpisodeTrace(int(seed), success, d_values, doubts))
    return traces


# -- per-episode scores and labels ---------------------------------------------------------------
def episode_labels(traces: Sequence[EpisodeTrace]) -> np.ndarray:
    """1 for a failed episode (positive), 0 for a successful one."""
    return np.array([int(t.failed) for t in traces], dtype=int)


def longest_low_run(d: Sequence[float], threshold: float = 0.5) -> int:
    """The longest run of consecutive steps with D < threshold (0 if none)."""
    best = run = 0
    for value in d:
        run = run + 1 if value < threshold else 0
        best = max(best, run)
    return best


def fire_fires(d: Sequence[float], beta: int, threshold: float = 0.5) -> bool:
    """Whether FIRE's fixed-beta predictor predicts a failure at some step of ``d``."""
    return first_prediction_step(d, beta, threshold) is not None


def max_doubt(doubt: Sequence[float] | None) -> float:
    """The episode's largest doubt (-inf for an empty episode: never above any threshold)."""
    return float(max(doubt)) if doubt else float("-inf")


@dataclass
class Counts:
    tp: int
    fp: int
    tn: int
    fn: int

    @property
    def tpr(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def fpr(self) -> float:
        return self.fp / (self.fp + self.tn) if self.fp + self.tn else float("nan")


def count(labels: np.ndarray, fired: np.ndarray) -> Counts:
    """Confusion counts of per-episode predictions ``fired`` against ``labels`` (1 = failed)."""
    labels, fired = np.asarray(labels).astype(bool), np.asarray(fired).astype(bool)
    return Counts(
        tp=int(np.sum(labels & fired)),
        fp=int(np.sum(~labels & fired)),
        tn=int(np.sum(~labels & ~fired)),
        fn=int(np.sum(labels & ~fired)),
    )


def _rates(labels: np.ndarray, fired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TPR and FPR of many predictors at once: ``fired`` is (n_points, n_episodes)."""
    labels = np.asarray(labels).astype(bool)
    pos, neg = max(int(labels.sum()), 1), max(int((~labels).sum()), 1)
    tpr = (fired & labels).sum(axis=-1) / pos
    fpr = (fired & ~labels).sum(axis=-1) / neg
    return tpr, fpr


def _auc(labels: np.ndarray, fpr: np.ndarray, tpr: np.ndarray) -> float | None:
    """Trapezoid AUC (sklearn) of the curve closed with (0, 0) and (1, 1); None with one class."""
    from sklearn.metrics import auc

    labels = np.asarray(labels).astype(bool)
    if labels.all() or not labels.any():
        return None
    x = np.concatenate([[0.0], np.asarray(fpr, float), [1.0]])
    y = np.concatenate([[0.0], np.asarray(tpr, float), [1.0]])
    order = np.lexsort((y, x))
    return float(auc(x[order], y[order]))


def _curve(labels, fired, params, name: str) -> dict:
    tpr, fpr = _rates(labels, fired)
    rows = [count(labels, f) for f in fired]
    return {
        name: [_jsonable(p) for p in params],
        "tpr": tpr.tolist(),
        "fpr": fpr.tolist(),
        "tp": [r.tp for r in rows],
        "fp": [r.fp for r in rows],
        "tn": [r.tn for r in rows],
        "fn": [r.fn for r in rows],
        "auc": _auc(labels, fpr, tpr),
    }


def _jsonable(x):
    if isinstance(x, float | np.floating) and not np.isfinite(x):
        return None if np.isnan(x) else ("inf" if x > 0 else "-inf")
    return x.item() if isinstance(x, np.generic) else x


# -- ROC curves ----------------------------------------------------------------------------------
def fire_betas(runs: np.ndarray) -> np.ndarray:
    """beta = 1 .. longest run + 1 (the last fires on no episode)."""
    return np.arange(1, int(np.max(runs, initial=0)) + 2)


def fire_roc(traces: Sequence[EpisodeTrace], threshold: float = 0.5) -> dict:
    """FIRE's ROC over beta: fires iff the longest run of D < threshold is >= beta."""
    labels = episode_labels(traces)
    runs = np.array([longest_low_run(t.d, threshold) for t in traces])
    betas = fire_betas(runs)
    fired = runs[None, :] >= betas[:, None]
    out = _curve(labels, fired, betas.tolist(), "beta")
    out["threshold"] = threshold
    return out


def doubt_thresholds(peaks: np.ndarray) -> np.ndarray:
    """tau = -inf (fires on every non-empty episode) and each distinct episode maximum."""
    finite = np.unique(peaks[np.isfinite(peaks)])
    return np.concatenate([[-np.inf], finite])


def ensemble_roc(traces: Sequence[EpisodeTrace]) -> dict:
    """The ensemble's ROC over the doubt threshold: fires iff max doubt > tau."""
    labels = episode_labels(traces)
    peaks = np.array([max_doubt(t.doubt) for t in traces])
    taus = doubt_thresholds(peaks)
    fired = peaks[None, :] > taus[:, None]
    return _curve(labels, fired, taus.tolist(), "doubt_threshold")


def upper_left_envelope(fpr: np.ndarray, tpr: np.ndarray) -> np.ndarray:
    """Indices of the points not dominated by another (FPR <= and TPR >=, one strictly), by FPR."""
    fpr, tpr = np.asarray(fpr, float), np.asarray(tpr, float)
    order = np.lexsort((-tpr, fpr))  # by FPR ascending, TPR descending within equal FPR
    keep, best = [], -np.inf
    for i in order:
        if tpr[i] > best:
            keep.append(int(i))
            best = tpr[i]
    return np.array(keep, dtype=int)


def or_roc(
    traces: Sequence[EpisodeTrace], threshold: float = 0.5, fixed_beta: int | None = None
) -> dict:
    """FIRE OR ensemble: the joint (beta, tau) grid's upper-left envelope, and beta fixed."""
    labels = episode_labels(traces)
    runs = np.array([longest_low_run(t.d, threshold) for t in traces])
    peaks = np.array([max_doubt(t.doubt) for t in traces])
    betas = np.concatenate([fire_betas(runs), [np.inf]])  # inf: FIRE switched off
    taus = np.concatenate([doubt_thresholds(peaks), [np.inf]])  # inf: ensemble switched off
    fire_fired = runs[None, :] >= betas[:, None]  # (n_beta, n_ep)
    ens_fired = peaks[None, :] > taus[:, None]  # (n_tau, n_ep)
    grid = fire_fired[:, None, :] | ens_fired[None, :, :]  # (n_beta, n_tau, n_ep)
    flat = grid.reshape(-1, len(traces))
    tpr, fpr = _rates(labels, flat)
    keep = upper_left_envelope(fpr, tpr)
    b_idx, t_idx = np.unravel_index(keep, grid.shape[:2])
    envelope = _curve(
        labels,
        flat[keep],
        [[_jsonable(betas[b]), _jsonable(taus[t])] for b, t in zip(b_idx, t_idx, strict=True)],
        "beta_and_doubt_threshold",
    )
    envelope["grid_points"] = int(len(flat))
    out = {"envelope": envelope}
    if fixed_beta is not None:
        fired = (runs >= fixed_beta)[None, :] | ens_fired
        curve = _curve(labels, fired, taus.tolist(), "doubt_threshold")
        curve["beta"] = int(fixed_beta)
        out["fixed_beta"] = curve
    return out


def mean_d_per_step(traces: Sequence[EpisodeTrace]) -> dict:
    """Mean D at each time step over the successful and over the failed episodes.

    Episodes have different lengths (a success ends one early), so step t averages the
    episodes still running at t; ``count`` says how many.
    """
    out = {}
    for name, group in (
        ("success", [t for t in traces if t.success]),
        ("failure", [t for t in traces if t.failed]),
    ):
        length = max((t.steps for t in group), default=0)
        sums, counts = np.zeros(length), np.zeros(length, dtype=int)
        for t in group:
            sums[: t.steps] += t.d
            counts[: t.steps] += 1
        mean = np.divide(sums, counts, out=np.full(length, np.nan), where=counts > 0)
        out[name] = {
            "episodes": len(group),
            "mean": [float(x) for x in mean],
            "count": counts.tolist(),
            "overall_mean": float(np.mean(np.concatenate([t.d for t in group])))
            if group and any(t.steps for t in group)
            else None,
        }
    return out


def evaluate_traces(
    traces: Sequence[EpisodeTrace], threshold: float = 0.5, checkpoint_beta: int | None = None
) -> dict:
    """All of the above for one snapshot, as one JSON-serializable dict."""
    labels = episode_labels(traces)
    result: dict = {
        "episodes": len(traces),
        "failures": int(labels.sum()),
        "successes": int(len(labels) - labels.sum()),
        "success_rate": float(1 - labels.mean()) if len(labels) else None,
        "threshold": threshold,
        "fire": fire_roc(traces, threshold),
        "mean_d": mean_d_per_step(traces),
    }
    if checkpoint_beta is not None:
        fired = [fire_fires(t.d, checkpoint_beta, threshold) for t in traces]
        c = count(labels, np.array(fired))
        result["fire_at_checkpoint_beta"] = {
            "beta": int(checkpoint_beta),
            **asdict(c),
            "tpr": _jsonable(c.tpr),
            "fpr": _jsonable(c.fpr),
        }
    if traces and all(t.doubt is not None for t in traces):
        result["ensemble"] = ensemble_roc(traces)
        result["or"] = or_roc(traces, threshold, checkpoint_beta)
    result["per_episode"] = [
        {
            "seed": t.seed,
            "success": t.success,
            "steps": t.steps,
            "longest_low_run": longest_low_run(t.d, threshold),
            "mean_d": float(np.mean(t.d)) if t.d else None,
            "max_doubt": _jsonable(max_doubt(t.doubt)) if t.doubt is not None else None,
        }
        for t in traces
    ]
    return result


def save_traces(traces: Sequence[EpisodeTrace], path: Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps([asdict(t) for t in traces]))
    return path


def load_traces(path: Path) -> list[EpisodeTrace]:
    return [EpisodeTrace(**row) for row in json.loads(Path(path).read_text())]


# -- plots ---------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt_auc(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _closed(curve: dict) -> tuple[list[float], list[float]]:
    pts = sorted(zip(curve["fpr"], curve["tpr"], strict=True))
    return [0.0] + [p[0] for p in pts] + [1.0], [0.0] + [p[1] for p in pts] + [1.0]


def plot_roc(results: dict[str, dict], out_path: Path, title: str = "") -> Path:
    """One panel per snapshot (``{label: evaluate_traces(...)}``): FIRE, ensemble, OR."""
    plt = _pyplot()
    n = max(1, len(results))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    for ax, (label, res) in zip(axes[0], results.items(), strict=False):
        curves: list[tuple[str, dict, str]] = [("FIRE (over beta)", res["fire"], "-")]
        if "ensemble" in res:
            curves.append(("ensemble doubt", res["ensemble"], "-"))
            curves.append(("FIRE OR ensemble (envelope)", res["or"]["envelope"], "-"))
            if "fixed_beta" in res["or"]:
                fb = res["or"]["fixed_beta"]
                curves.append((f"FIRE OR ensemble (beta={fb['beta']})", fb, "--"))
        for name, curve, style in curves:
            x, y = _closed(curve)
            ax.plot(x, y, style, drawstyle="default", label=f"{name}, AUC {_fmt_auc(curve['auc'])}")
        if "fire_at_checkpoint_beta" in res:
            p = res["fire_at_checkpoint_beta"]
            if p["fpr"] is not None and p["tpr"] is not None:
                ax.scatter([p["fpr"]], [p["tpr"]], color="k", zorder=3, s=15)
        ax.plot([0, 1], [0, 1], ":", color="grey", lw=0.8)
        note = " (D untrained)" if res.get("snapshot", {}).get("warmed_up") is False else ""
        ax.set_title(f"{label}: {res['failures']} failed / {res['episodes']} ep{note}", fontsize=9)
        ax.set_xlabel("false positive rate")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=7)
    axes[0][0].set_ylabel("true positive rate")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


def plot_mean_d(result: dict, out_path: Path, title: str = "", threshold: float = 0.5) -> Path:
    """Mean D per time step, successful vs failed episodes (from ``evaluate_traces``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name, color in (("success", "tab:green"), ("failure", "tab:red")):
        group = result["mean_d"][name]
        if group["episodes"]:
            ax.plot(
                np.arange(len(group["mean"])),
                group["mean"],
                color=color,
                label=f"{name} ({group['episodes']} ep)",
            )
    ax.axhline(threshold, ls=":", color="grey", lw=0.8)
    ax.set_xlabel("time step")
    ax.set_ylabel("mean D(s, pi(s))")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
    return out_path


@dataclass
class SnapshotEval:
    """What ``evaluate_snapshot`` hands back: the traces and their evaluation."""

    traces: list[EpisodeTrace] = field(default_factory=list)
    result: dict = field(default_factory=dict)


def evaluate_snapshot(
    env,
    policy,
    normalization,
    seeds: Iterable[int],
    ensemble=None,
    progress: bool = True,
    desc: str = "roc episodes",
) -> SnapshotEval:
    """Roll out and evaluate one snapshot; the FIRE threshold and beta come from the policy."""
    traces = rollout_traces(env, policy, normalization, seeds, ensemble, progress, desc)
    predictor = policy.failure_predictor
    result = evaluate_traces(traces, predictor.threshold, predictor.beta)
    return SnapshotEval(traces, result)
