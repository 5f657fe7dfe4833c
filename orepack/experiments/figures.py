"""The figures of a run (matplotlib, headless): Fig. 6-10 from ``results.json`` and Fig. 11
(ours), the packed bins of several methods on one instance."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..ores import load_instances
from .harness import checkpoint_name
from .profiles import METHODS, PAPER, TRAIN_LIBRARY
from .rollouts import play_board

__all__ = ["write_figures", "board_figure"]


def write_figures(results: dict, out: Path) -> list[Path]:
    """Fig. 6-10 as PNG (matplotlib, headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {m.key: m.label for m in METHODS}
    written = []
    tag = " (smoke test)" if results["profile"]["smoke"] else ""
    # Fig. 6: learning curves of the learners trained here
    libs = sorted({r["library"] for r in results["training"]})
    fig, axes = plt.subplots(
        1, max(1, len(libs)), figsize=(6 * max(1, len(libs)), 4), squeeze=False
    )
    for ax, lib in zip(axes[0], libs, strict=False):
        for r in results["training"]:
            if r["library"] != lib:
                continue
            rows = (
                list(csv.DictReader((out / r["csv"]).open())) if (out / r["csv"]).exists() else []
            )
            xs = [int(x["step"]) for x in rows if x["mean_pd"] not in ("", "nan")]
            ys = [float(x["mean_pd"]) for x in rows if x["mean_pd"] not in ("", "nan")]
            if xs:
                ax.plot(xs, ys, marker=".", ms=3, label=r["name"].replace(f"-{lib}", ""))
        ax.set_title(f"{lib}: PD of the last 100 training episodes")
        ax.set_xlabel("env steps")
        ax.set_ylabel("packing density")
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=7)
    fig.suptitle("Fig. 6 — learning curves" + tag)
    fig.tight_layout()
    written.append(_save(fig, out / "fig6_learning_curves.png", plt))
    # Fig. 7: ablation
    ab = results["ablation_cells"] or {"(not cached)": {"mean": 0.0, "ci95": 0.0}}
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(
        list(ab),
        [c["mean"] for c in ab.values()],
        yerr=[c["ci95"] for c in ab.values()],
        color=["tab:blue", "tab:orange", "tab:green", "tab:red"][: len(ab)],
        capsize=4,
    )
    lo = min((c["mean"] for c in ab.values()), default=0.9)  # none yet: --cached-only
    ax.set_ylim(max(0.0, lo - 0.1), 1.0)
    ax.set_ylabel("mean PD, table 1 instances")
    ax.set_title("Fig. 7 — ablation (MWRL, OP-1s)" + tag)
    fig.tight_layout()
    written.append(_save(fig, out / "fig7_ablation.png", plt))
    # Fig. 8: overall average PD per method
    ov = results["overall"]
    keys = list(ov)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.bar(
        [labels[k] for k in keys],
        [ov[k]["mean"] for k in keys],
        yerr=[ov[k]["ci95"] for k in keys],
        capsize=3,
        color=[
            {"planner": "tab:gray", "sequence": "tab:olive", "agent": "tab:green"}.get(
                next(m for m in METHODS if m.key == k).kind, "tab:blue"
            )
            for k in keys
        ],
    )
    ax.set_ylim(max(0.0, min((ov[k]["mean"] for k in keys), default=0.9) - 0.1), 1.0)
    ax.set_ylabel("average PD, tables 1–3")
    ax.set_title(
        "Fig. 8 — overall average packing density (grey: offline planners, olive: "
        "knowing the sequence, green: the after-state agent)" + tag
    )
    plt.setp(ax.get_xticklabels(), rotation=35, ha="right", fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig8_overall_pd.png", plt))
    # Fig. 9: dangerous share
    dg = results["dangerous"]
    keys = list(dg)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.bar([labels[k] for k in keys], [dg[k] for k in keys], color="tab:red")
    ax.set_ylabel("share of decisions that were forbidden")
    ax.set_title("Fig. 9 — dangerous actions per method (tables 1–3)" + tag)
    plt.setp(ax.get_xticklabels(), rotation=35, ha="right", fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig9_dangerous.png", plt))
    # Fig. 10: decision time
    dm, dl = results["decision_ms"], results["decision_ms_large"]
    keys = list(dm)
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(keys))
    ax.bar(x - 0.2, [dm[k] for k in keys], 0.4, label="20×20")
    ax.bar(x + 0.2, [dl.get(k, np.nan) for k in keys], 0.4, label="60×60")
    for k, v in PAPER["decision_ms"].items():
        if k in keys:
            ax.scatter(
                [keys.index(k)],
                [v],
                marker="*",
                s=120,
                color="k",
                zorder=3,
                label="paper" if k == "mwrl" else None,
            )
    ax.set_yscale("log")
    ax.set_xticks(x, [labels[k] for k in keys], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("ms per decision (planners: per instance)")
    ax.set_title("Fig. 10 — decision time" + tag)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "fig10_decision_time.png", plt))
    return written


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def board_figure(
    results: dict,
    out: Path,
    instance: str = "S-10-1",
    methods: Sequence[str] = (
        "toledo",
        "albano",
        "mwrl-default",
        "ppo-default",
        "mwrl",
        "greedy-reward",
        "lookahead",
        "bottom-left",
        "agent-op1s",
        "expectimax-contact",
        "agent-op2s",
        "lookahead-contact",
    ),
) -> Path | None:
    """Fig. 11 (ours): the packed bins of several methods on one instance (the online methods
    on the first seed), each ore in its own colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..policies import make_policy
    from ..policies.learned import LearnedPolicy, default_checkpoint

    table = next(
        (
            t
            for t in ("table1", "table2", "table3", "table4")
            if instance in results.get(t + "_cells", {})
        ),
        None,
    )
    if table is None:
        return None
    row = results[table + "_cells"][instance]
    inst = load_instances()[instance]
    lib, seed = inst.library, results["profile"]["seed"]
    by_id = {}
    boards: list[tuple[str, np.ndarray, float]] = []
    labels = {m.key: m.label for m in METHODS}
    models = Path(out) / "models" / results["profile"]["name"]
    for key in methods:
        if key not in row:
            continue
        m = next(mm for mm in METHODS if mm.key == key)
        L, W = inst.bin
        board = np.zeros((L, W), np.int32)
        if m.kind == "planner":
            from ..ores import resolve_instance

            if not by_id:
                by_id = {o.id: o for o in resolve_instance(lib, instance)[1]}
            for i, (oid, k, x, y) in enumerate(row[key]["placements"]):
                r = by_id[oid].rotation(k)
                board[x : x + r.shape[0], y : y + r.shape[1]][r > 0] = i + 1
        else:
            if m.kind in ("heuristic", "search", "agent"):
                pol: Any = make_policy(
                    m.policy or key, library=lib, mode=m.mode, bin=inst.bin, instance=instance
                )
            elif m.kind == "learned":
                name = checkpoint_name(m.algo or m.key, m.mode, TRAIN_LIBRARY[table])
                pol = LearnedPolicy.load(models / f"{name}.json")
            else:
                pol = LearnedPolicy.load(
                    default_checkpoint(key.split("-")[0], lib, inst.bin, m.mode)[0]
                )
            board = play_board(pol, lib, instance, m.mode, seed)
        boards.append((labels[key], board, float((board > 0).mean())))
    if not boards:
        return None
    cols = min(4, len(boards))
    rows_n = (len(boards) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.2 * cols, 3.4 * rows_n), squeeze=False)
    rng = np.random.default_rng(0)
    cmap = matplotlib.colors.ListedColormap(
        np.vstack([[1, 1, 1], 0.25 + 0.7 * rng.random((400, 3))])
    )
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, board, pd) in zip(axes.ravel(), boards, strict=False):
        ax.imshow(
            np.where(board > 0, 1 + (board - 1) % 400, 0),
            cmap=cmap,
            vmin=0,
            vmax=400,
            interpolation="nearest",
        )
        ax.set_title(f"{label}\nPD {pd:.3f}", fontsize=9)
    fig.suptitle(
        f"Packed bins on {instance} (online methods: seed {seed}; x = 0 at the top, "
        "the bottom of the bin is the last row)",
        fontsize=9,
    )
    fig.tight_layout()
    return _save(fig, Path(out) / "fig11_boards.png", plt)
