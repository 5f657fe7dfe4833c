"""The Markdown tables of a run: one file per table, plus the ablation, the per-method summary
(overall PD, dangerous share, decision time) and the paired differences."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .paper import PAPER_COLUMNS, PAPER_TABLES
from .profiles import METHODS, PAPER, TRAIN_LIBRARY

__all__ = ["write_tables", "paper_beside", "TITLES"]

#: our results key -> the paper's column it plays (the inverse of PAPER_COLUMNS)
OURS_TO_PAPER = {v: k for k, v in PAPER_COLUMNS.items()}


def _fmt(
    cell: dict | None, best: bool = False, episodes: int | None = None, seeds: bool = False
) -> str:
    """A cell: mean ± CI, ``(n=…)`` when it played fewer episodes (``seeds``: an online-style
    cell even with one episode, unlike a planner's single solve)."""
    if cell is None:
        return "–"
    if cell["n"] == 1 and seeds:
        s = f"{cell['mean']:.3f} (n=1)"
    elif cell["n"] == 1:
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


def _ranks(values: list[float]) -> np.ndarray:
    """Ranks (0 = smallest) with ties given their mean rank."""
    v = np.asarray(values, float)
    order = v.argsort(kind="stable")
    r = np.empty(len(v))
    r[order] = np.arange(len(v))
    for x in np.unique(v):
        r[v == x] = r[v == x].mean()
    return r


def spearman(a: list[float], b: list[float]) -> float | None:
    """Spearman rank correlation of two equally long lists (None below 3 values)."""
    if len(a) < 3:
        return None
    ra, rb = _ranks(a), _ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return None
    return float(np.corrcoef(ra, rb)[0, 1])


def paper_beside(table: str, cells: dict, episodes: int) -> list[str]:
    """Markdown lines: the paper's value beside ours for every column the paper has, the
    gaps MWRL - Toledo and MWRL - PPO in both, and the rank agreement per instance."""
    paper = PAPER_TABLES.get(table)
    if not paper:
        return [
            "",
            "## The paper's values beside ours",
            "",
            "The paper has no such table (this one is ours): no paper values to show.",
        ]
    cols = [c for c in PAPER_COLUMNS if any(c in row for row in paper.values())]
    lines = [
        "",
        "## The paper's values beside ours",
        "",
        "*Different libraries* (the paper's are its own, shown only in its figures): compare "
        "orderings and gaps (method A − method B on the same instance), not absolute densities. "
        "Ours is the column that plays the paper's method: for Toledo and Albano the paper's "
        "protocol (the learners' random sequence, arrival order, rolling horizon: the "
        "*(sequence)* columns, fewer seeds, `(n=…)`), not the offline upper bounds. "
        "ρ: Spearman rank correlation between the paper's and our values over the columns of "
        "the row (1: the same ordering).",
        "",
    ]
    head = ["instance"]
    for c in cols:
        head += [f"{c} paper", "ours"]
    gaps = [(a, b) for a, b in (("MWRL", "Toledo"), ("MWRL", "PPO")) if a in cols and b in cols]
    for a, b in gaps:
        head += [f"{a} − {b} paper", "ours"]
    head.append("ρ")
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|---" * len(head) + "|")
    sums: dict[str, list[float]] = {}
    for iid, prow in paper.items():
        row = cells.get(iid, {})
        out = [iid]
        pv, ov = [], []
        for c in cols:
            ours = row.get(PAPER_COLUMNS[c])
            out.append(f"{prow[c]:.3f}" if c in prow else "–")
            if ours is None:
                out.append("–")
            else:
                s = f"{ours['mean']:.3f}"
                if ours["n"] not in (1, episodes):
                    s += f" (n={ours['n']})"
                out.append(s)
            if c in prow and ours is not None:
                pv.append(prow[c])
                ov.append(ours["mean"])
                sums.setdefault(c, []).append(prow[c])
                sums.setdefault("ours " + c, []).append(ours["mean"])
        for a, b in gaps:
            oa, ob = row.get(PAPER_COLUMNS[a]), row.get(PAPER_COLUMNS[b])
            out.append(f"{prow[a] - prow[b]:+.3f}")
            out.append("–" if oa is None or ob is None else f"{oa['mean'] - ob['mean']:+.3f}")
        rho = spearman(pv, ov)
        out.append("–" if rho is None else f"{rho:+.2f}")
        lines.append("| " + " | ".join(out) + " |")
    avg = ["*average*"]
    for c in cols:
        p_, o_ = sums.get(c), sums.get("ours " + c)
        avg.append(f"{np.mean(p_):.3f}" if p_ else "–")
        avg.append(f"{np.mean(o_):.3f}" if o_ else "–")
    avg += ["", ""] * len(gaps) + [""]
    lines.append("| " + " | ".join(avg) + " |")
    lines.append("")
    lines.append(
        "Averages over the instances where both values exist. The paper's values: its "
        f"{'Table ' + table[-1]} (100 simulations per cell)."
    )
    return lines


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
        "information, upper bounds: one deterministic solve per instance (Toledo: solution, "
        "proven bound and gap). Toledo (sequence) and Albano (sequence) are the paper's "
        "protocol for them (§4.4): the same random sequences as the others, each packed in "
        "arrival order with a rolling horizon over the next ores of the sequence (they know "
        "the sequence, the online methods do not), on the first seeds only, `(n=…)`. "
        "**Bold**: the best online method of the row.\n"
    )
    paper = f"\n*Paper's numbers:* {PAPER['note']}\n"
    written = []
    for t in ("table1", "table2", "table3", "table4"):
        cells = results.get(t + "_cells")
        if not cells:
            continue
        keys = [m.key for m in METHODS if any(m.key in row for row in cells.values())]
        labels = {m.key: m.label for m in METHODS}
        kinds = {m.key: m.kind for m in METHODS}
        lines = [f"# {TITLES[t]}", smoke, head]
        lines.append("| instance | " + " | ".join(labels[k] for k in keys) + " |")
        lines.append("|---|" + "---|" * len(keys))
        for iid, row in cells.items():
            # bold among the cells that played every episode (a capped cell saw fewer seeds)
            online = [
                k
                for k in keys
                if k in row and row[k]["n"] == p["episodes"] > 1 and kinds[k] != "sequence"
            ]
            best = max(online, key=lambda k: row[k]["mean"]) if online else None
            lines.append(
                f"| {iid} | "
                + " | ".join(
                    _fmt(row.get(k), k == best, p["episodes"], kinds[k] == "sequence") for k in keys
                )
                + " |"
            )
        means = {k: [row[k]["mean"] for row in cells.values() if k in row] for k in keys}
        lines.append(
            "| *average* | "
            + " | ".join(
                f"{np.mean(means[k]):.3f}"
                + ("" if len(means[k]) == len(cells) else f" ({len(means[k])} of {len(cells)})")
                for k in keys
            )
            + " |"
        )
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
        for k, iids in results.get("missing", {}).items():
            here = [i for i in iids if i in cells]
            if here and k in labels:
                lines.append(
                    f"- {labels[k]}: not computed yet on {', '.join(here)} (this run was "
                    "`--cached-only`: tables from the cells cached so far; `–`)."
                )
        lines += paper_beside(t, cells, p["episodes"])
        lines.append(paper)
        path = out / f"{t}.md"
        path.write_text("\n".join(lines) + "\n")
        written.append(path)
    # ablation
    ab = results["ablation_cells"]
    iids = list(next(iter(ab.values()))["per_instance"]) if ab else []
    lines = [
        "# Fig. 7 — ablation (MWRL, OP-1s, library 1, same training budget)",
        smoke,
        "Mean PD over table 1's instances (each the mean of the seeded episodes) ± 95% CI.\n",
        "| variant | mean PD | " + " | ".join(iids) + " |",
        "|---|---|" + "---|" * len(iids),
    ]
    if not ab:
        lines.append("\nNo variant has all its cells cached (a `--cached-only` run).")
    for v, c in ab.items():
        lines.append(
            f"| {v} | {c['mean']:.3f} ± {c['ci95']:.3f} | "
            + " | ".join(f"{x['mean']:.3f} ± {x['ci95']:.3f}" for x in c["per_instance"].values())
            + " |"
        )
    lines.append(
        "\n*The paper:* its ablation (Fig. 7) is a figure of learning curves without numbers; "
        "its text says the NFM matters most and the attention helps (orderings only)."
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
        "| method | overall PD | paper overall PD | dangerous share | decision ms (20×20) | "
        "decision ms (60×60) | paper decision ms |",
        "|---|---|---|---|---|---|---|",
    ]
    paper_overall = {}
    for col, key in PAPER_COLUMNS.items():
        vals = [row[col] for tab in PAPER_TABLES.values() for row in tab.values() if col in row]
        if vals:
            paper_overall[key] = (float(np.mean(vals)), len(vals))
    for m in METHODS:
        o = results["overall"].get(m.key)
        if o is None:
            continue
        d = results["dangerous"].get(m.key)
        s = results["decision_ms"].get(m.key)
        lg = results["decision_ms_large"].get(m.key)
        pp = PAPER["decision_ms"].get(m.key)
        po = paper_overall.get(m.key)
        ns = [
            row[m.key]
            for t in ("table1", "table2", "table3")
            for row in results.get(t + "_n", {}).values()
            if m.key in row
        ]
        ov = f"{o['mean']:.3f}" + (" (cells of 1 run: no CI)" if 1 in ns else f" ± {o['ci95']:.3f}")
        n_all = max(v["instances"] for v in results["overall"].values())
        if o.get("instances", n_all) < n_all:  # not comparable with the full averages
            ov += f" (over {o['instances']} of {n_all} instances)"
        lines.append(
            f"| {labels[m.key]} | {ov} | "
            f"{'–' if po is None else f'{po[0]:.3f} ({po[1]} cells)'} | "
            f"{'–' if d is None else f'{d:.4f}'} | {'–' if s is None else f'{s:.2f}'} | "
            f"{'–' if lg is None else f'{lg:.2f}'} | {'n/a' if pp is None else f'{pp:.0f}'} |"
        )
    lines.append(
        "\n*Paper overall PD*: the mean of the paper's cells of its Tables 1–3 for the "
        "column (its Table 3 has only Toledo and MWRL), on its own libraries: compare the "
        "ordering of the methods, not the values. The paper's Fig. 9 (dangerous actions) has "
        "no numbers; its text says none for PPO, MWRL, Toledo and Albano, some for Q-learning, "
        "DDQN and Dueling DQN. Its decision times: MWRL 0.53 s, Toledo 16.27 s per decision."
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
    # the paper's own gaps for the pairs of two paper columns
    for pair in results["paired"]:
        a, b = pair.split(" - ")
        pa, pb = OURS_TO_PAPER.get(a), OURS_TO_PAPER.get(b)
        if pa is None or pb is None:
            continue
        vals = []
        for i in iids:
            tab = next((t for t in PAPER_TABLES.values() if i in t), {})
            r = tab.get(i, {})
            vals.append(f"{r[pa] - r[pb]:+.3f}" if pa in r and pb in r else "–")
        lines.append(f"| paper: {pair} | " + " | ".join(vals) + " |")
    lines.append(
        "\n*paper:* rows are the paper's gap of the same two methods (its Tables 1–3, its own "
        "libraries, means of 100 simulations, no CI): compare signs and sizes, not values."
    )
    (out / "paired.md").write_text("\n".join(lines) + "\n")
    written.append(out / "paired.md")
    return written
