"""The Markdown tables of a run: one file per table, plus the ablation, the per-method summary
(overall PD, dangerous share, decision time) and the paired differences."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .profiles import METHODS, PAPER, TRAIN_LIBRARY

__all__ = ["write_tables", "TITLES"]


def _fmt(cell: dict | None, best: bool = False, episodes: int | None = None) -> str:
    if cell is None:
        return "–"
    if cell["n"] == 1:
        s = f"{cell['mean']:.3f}"
        if cell.get("bound") is not None:
            s += f" (≤{cell['bound']:.3f}, gap {100 * cell['gap']:.1f}%)"
        elif cell.get("restricted_bound") is not None:
            s += f" (grid {cell['extra'].get('grid')}, no valid bound)"
    else:
        s = f"{cell['mean']:.3f} ± {cell['ci95']:.3f}"
        if episodes is not None and cell["n"] != episodes:
            s += f" (n={cell['n']})"
    return f"**{s}**" if best else s


TITLES = {
    "table1": "Table 1 — library 1 (20×20), instances S-5-1 … S-20-1",
    "table2": "Table 2 — library 2, E1–E3 (bins 40×60, 60×60, 80×60)",
    "table3": "Table 3 — generalization ores (never seen in training), E-1 and E-2",
    "table4": "Table 4 (ours) — ESICUP shapes rasterized into libraries (never seen in training)",
}


def write_tables(results: dict, out: Path) -> list[Path]:
    """One Markdown file per table (plus ablation, dangerous, decision time, paired)."""
    p = results["profile"]
    smoke = (
        (
            f"\n> **Smoke-test profile (`{p['name']}`): the learners are barely trained and "
            "the episodes few; these numbers are not results.**\n"
        )
        if p["smoke"]
        else ""
    )
    head = (
        f"Mean packing density over {p['episodes']} seeded episodes (seeds {p['seed']}…"
        f"{p['seed'] + p['episodes'] - 1}, the same for every method of a row) ± the 95% "
        "t confidence interval. Toledo and Albano are offline planners with full "
        "information: one deterministic solve per instance (Toledo: solution, proven bound "
        "and gap). **Bold**: the best online method of the row.\n"
    )
    paper = f"\n*Paper's numbers:* {PAPER['note']}\n"
    written = []
    for t in ("table1", "table2", "table3", "table4"):
        cells = results.get(t + "_cells")
        if not cells:
            continue
        keys = [m.key for m in METHODS if any(m.key in row for row in cells.values())]
        labels = {m.key: m.label for m in METHODS}
        lines = [f"# {TITLES[t]}", smoke, head]
        lines.append("| instance | " + " | ".join(labels[k] for k in keys) + " |")
        lines.append("|---|" + "---|" * len(keys))
        for iid, row in cells.items():
            # bold among the cells that played every episode (a capped cell saw fewer seeds)
            online = [k for k in keys if k in row and row[k]["n"] == p["episodes"] > 1]
            best = max(online, key=lambda k: row[k]["mean"]) if online else None
            lines.append(
                f"| {iid} | "
                + " | ".join(_fmt(row.get(k), k == best, p["episodes"]) for k in keys)
                + " |"
            )
        means = {k: np.mean([row[k]["mean"] for row in cells.values() if k in row]) for k in keys}
        lines.append("| *average* | " + " | ".join(f"{means[k]:.3f}" for k in keys) + " |")
        lines.append("")
        lines.append(
            "Columns of the paper: "
            + ", ".join(labels[m.key] for m in METHODS if m.in_paper)
            + "; the others are ours. Learners trained on "
            f"`{TRAIN_LIBRARY[t]}` ({results['profile']['train_steps'][TRAIN_LIBRARY[t]]} "
            "env steps each, seed 0)."
        )
        notes: dict[str, list[str]] = {}
        for row in cells.values():
            for k, c in row.items():
                if c.get("note") and c["note"] not in notes.setdefault(k, []):
                    notes[k].append(c["note"])
        for k, ns in notes.items():
            stems = sorted({n.split(":")[0] for n in ns})
            lines.append(f"- {labels[k]}: embedded model {', '.join(stems)} (e.g. {ns[0]})")
        caps = results["profile"].get("episode_caps", {})
        for k, (small, large) in caps.items():
            if k in keys or k in results.get("skipped", {}):
                lines.append(
                    f"- {labels[k]}: too slow per decision to play every episode: the "
                    f"first {small} seeds on bins of up to 1000 cells, {large} on larger "
                    "bins (0: not run; `–`), the same sequences as the others' first ones."
                )
        for k, why in results.get("unavailable", {}).items():
            lines.append(f"- {labels[k]}: not available ({why}).")
        lines.append(paper)
        path = out / f"{t}.md"
        path.write_text("\n".join(lines) + "\n")
        written.append(path)
    # ablation
    ab = results["ablation_cells"]
    lines = [
        "# Fig. 7 — ablation (MWRL, OP-1s, library 1, same training budget)",
        smoke,
        "Mean PD over table 1's instances (each the mean of the seeded episodes) ± 95% CI.\n",
        "| variant | mean PD | " + " | ".join(next(iter(ab.values()))["per_instance"]) + " |",
        "|---|---|" + "---|" * len(next(iter(ab.values()))["per_instance"]),
    ]
    for v, c in ab.items():
        lines.append(
            f"| {v} | {c['mean']:.3f} ± {c['ci95']:.3f} | "
            + " | ".join(f"{x['mean']:.3f} ± {x['ci95']:.3f}" for x in c["per_instance"].values())
            + " |"
        )
    (out / "ablation.md").write_text("\n".join(lines) + "\n")
    written.append(out / "ablation.md")
    # dangerous, overall, decision time
    labels = {m.key: m.label for m in METHODS}
    lines = [
        "# Fig. 8 / Fig. 9 / decision time — per method",
        smoke,
        "Overall: mean of the cell means of tables 1–3 (± 95% CI of that average). "
        "Dangerous: share of decisions that chose a forbidden action (tables 1–3). "
        f"Decision: median ms per decision at batch 1 on {p['timing_instances'][0]} (20×20) "
        f"and {p['timing_instances'][1]} (60×60); for the planners, the solve time of a whole "
        "instance (mean over table 1 / table 2).\n",
        "| method | overall PD | dangerous share | decision ms (20×20) | decision ms (60×60) | paper decision ms |",
        "|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        o = results["overall"].get(m.key)
        if o is None:
            continue
        d = results["dangerous"].get(m.key)
        s = results["decision_ms"].get(m.key)
        lg = results["decision_ms_large"].get(m.key)
        pp = PAPER["decision_ms"].get(m.key)
        lines.append(
            f"| {labels[m.key]} | {o['mean']:.3f} ± {o['ci95']:.3f} | "
            f"{'–' if d is None else f'{d:.4f}'} | {'–' if s is None else f'{s:.2f}'} | "
            f"{'–' if lg is None else f'{lg:.2f}'} | {'n/a' if pp is None else f'{pp:.0f}'} |"
        )
    (out / "methods.md").write_text("\n".join(lines) + "\n")
    written.append(out / "methods.md")
    # paired differences
    lines = [
        "# Paired differences (same seeds): mean of PD(a) − PD(b) per episode ± 95% CI",
        smoke,
        "| pair | "
        + " | ".join(
            i
            for t in ("table1", "table2", "table3", "table4")
            for i in results.get(t + "_cells", {})
        )
        + " |",
    ]
    iids = [
        i for t in ("table1", "table2", "table3", "table4") for i in results.get(t + "_cells", {})
    ]
    lines.append("|---|" + "---|" * len(iids))
    for pair, row in results["paired"].items():
        lines.append(
            f"| {pair} | "
            + " | ".join(
                f"{row[i]['mean']:+.3f} ± {row[i]['ci95']:.3f}" if i in row else "–" for i in iids
            )
            + " |"
        )
    (out / "paired.md").write_text("\n".join(lines) + "\n")
    written.append(out / "paired.md")
    return written
