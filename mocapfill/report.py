"""Statistics, tables and plots of benchmark results."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from . import methods
from .outputs import write_json, write_png, write_text

ALPHA = 0.05
KNN = 3  # the k of the downstream k-NN check (Appendix A.2.1)


def summarise(table: pd.DataFrame, method_order: list[str], ratios: list[float]) -> dict:
    """Mean, std per method and ratio; the best method per ratio where a paired Student's
    t-test (the repetitions share masks and seeds) separates it from every other at 5 %, with
    every other method's paired difference from it; iteration counts of iterative methods."""
    out = {"methods": method_order, "ratios": ratios, "cells": {}, "best": {}, "paired": {}}
    for metric in ("rmse", "rmse_units", "seconds", "unfilled"):
        cells = {}
        for m in method_order:
            for r in ratios:
                v = table[(table.method == m) & (table.ratio == r)][metric].to_numpy(float)
                v = v[np.isfinite(v)]  # a repetition where the method filled nothing has no RMSE
                cells.setdefault(m, {})[str(r)] = {
                    "mean": float(np.mean(v)) if v.size else float("nan"),
                    "std": float(np.std(v, ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}
        out["cells"][metric] = cells
    for r in ratios:
        sub = table[table.ratio == r]
        # only methods that filled every removed entry in every repetition compete for "best"
        means = {m: sub[sub.method == m].rmse.mean() for m in method_order
                 if (sub[sub.method == m].unfilled == 0).all()}
        means = {m: v for m, v in means.items() if np.isfinite(v)}
        if not means:
            out["best"][str(r)] = {"method": None, "significant": False, "p_values": {}}
            continue
        best = min(means, key=means.get)
        significant = len(method_order) > 1
        pvalues, paired = {}, {}
        b = sub[sub.method == best].sort_values("repetition").rmse.to_numpy(float)
        for m in method_order:
            if m == best or m not in means:  # a method with no RMSE here cannot be compared
                continue
            o = sub[sub.method == m].sort_values("repetition").rmse.to_numpy(float)
            diff = o - b
            if b.size < 2 or not np.isfinite(o).all() or np.allclose(b, o):
                p = 1.0
            elif np.std(diff) <= 1e-12 * np.abs(diff).max():  # the same shift every time: t is infinite
                p = 0.0
            else:
                p = float(stats.ttest_rel(b, o).pvalue)
            pvalues[m] = p
            significant &= p < ALPHA
            # the method against the best over the shared repetitions: how much and how often worse
            paired[m] = {"diff_mean": float(np.mean(diff)),
                         "diff_std": float(np.std(diff, ddof=1)) if diff.size > 1 else 0.0,
                         "worse": int((diff > 0).sum()), "n": int(diff.size), "p": p}
        out["best"][str(r)] = {"method": best, "significant": bool(significant), "p_values": pvalues}
        out["paired"][str(r)] = paired
    out["iterations"] = _iterations(table, method_order, ratios)
    return out


def _iterations(table: pd.DataFrame, method_order: list[str], ratios: list[float]) -> dict:
    """Per iterative method and ratio: median and largest iteration count, and how many fits met
    their convergence test rather than stopping at the cap."""
    if "iterations" not in table:
        return {}
    out = {}
    for m in method_order:
        for r in ratios:
            rows = table[(table.method == m) & (table.ratio == r)]
            its = rows["iterations"].to_numpy(float)
            known = np.isfinite(its)
            if not known.any():
                continue
            # cells stored before a method reported convergence have iterations only
            flags = [c for c in rows["converged"].to_numpy(object)[known] if isinstance(c, (bool, np.bool_))]
            out.setdefault(m, {})[str(r)] = {"median": float(np.median(its[known])), "max": int(its[known].max()),
                                             "converged": int(sum(flags)), "checked": len(flags),
                                             "n": int(known.sum())}
    return out


def _mean_std(values) -> dict:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return {"mean": float(v.mean()) if v.size else float("nan"),
            "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def summarise_classes(rows: list[dict], method_order: list[str], ratios: list[float], names: list[str]) -> dict:
    """Per class: the RMSE of the joint (MTL) fit and, with --stl, of each class alone (Table
    6.6); per method with loadings, the mean factor-sharing distances of eq. 6.46; with
    --classify, the excess 3-NN misclassification."""
    out = {"names": names, "mtl": {}, "stl": {}, "sharing": {}, "knn": {}}
    for m in method_order:
        mine = [r for r in rows if r["method"] == m]
        for kind in ("mtl", "stl"):
            if any(kind in r for r in mine):
                out[kind][m] = {c: {str(q): _mean_std(r[kind][c] for r in mine if r["ratio"] == q and kind in r)
                                    for q in ratios} for c in names}
        shared = [np.array(r["sharing"], dtype=float) for r in mine if "sharing" in r]
        if shared:
            out["sharing"][m] = np.nanmean(np.stack(shared), axis=0).tolist()
        if any("knn_excess" in r for r in mine):
            out["knn"][m] = {str(q): _mean_std(r.get("knn_excess") for r in mine if r["ratio"] == q) for q in ratios}
    return out


def _table(summary: dict, metric: str, digits: int, bold: bool) -> list[str]:
    ratios = summary["ratios"]
    lines = _ratio_header(ratios)
    for m in summary["methods"]:
        cells = []
        for r in ratios:
            c = summary["cells"][metric][m][str(r)]
            text = f"{c['mean']:.{digits}f}({c['std']:.{digits}f})" if np.isfinite(c["mean"]) else "n/a"
            unfilled = summary["cells"]["unfilled"][m][str(r)]["mean"]
            if metric != "seconds" and unfilled > 0:
                # an RMSE over a sliver of the removed values (gap edges) says nothing: not shown
                text = "n/a" if unfilled > 0.5 else text
                text += f" [{100 * (1 - unfilled):.0f}% filled]"
            best = summary["best"][str(r)]
            if bold and best["method"] == m and best["significant"]:
                text = f"**{text}**"
            cells.append(text)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def _ratio_header(ratios) -> list[str]:
    return ["| method | " + " | ".join(f"{100 * r:.0f}%" for r in ratios) + " |", "|---|" + "---:|" * len(ratios)]


def _section(title: str, note: str, ratios) -> list[str]:
    return ["", f"## {title}", "", note, ""] + _ratio_header(ratios)


def _paired_table(summary: dict) -> list[str]:
    paired = summary.get("paired")
    if not paired or not any(paired.values()):
        return []
    ratios = summary["ratios"]
    lines = _section("Paired differences from each column's best",
                     "RMSE of the method minus the best's, mean(std) over the repetitions they share; in "
                     "brackets the repetitions where the method was the worse of the two, and the paired "
                     "t-test's p.", ratios)
    for m in summary["methods"]:
        cells = []
        for r in ratios:
            best = summary["best"][str(r)]["method"]
            c = paired.get(str(r), {}).get(m)
            if m == best:
                cells.append("best")
            elif c is None:
                cells.append("n/a")
            else:
                cells.append(f"{c['diff_mean']:+.3f}({c['diff_std']:.3f}) [{c['worse']}/{c['n']}, p {c['p']:.2g}]")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def _iterations_table(summary: dict) -> list[str]:
    its = summary.get("iterations")
    if not its:
        return []
    ratios = summary["ratios"]
    lines = _section("Iterations per fit", "Median (largest) iteration count; in brackets the fits that met "
                     "their convergence test rather than stopping at the iteration cap (of those "
                     "whose cells record it).", ratios)
    for m in summary["methods"]:
        if m in its:
            lines.append(f"| {m} | " + " | ".join(
                _iterations_cell(c) if (c := its[m].get(str(r))) else "n/a" for r in ratios) + " |")
    return lines


def _iterations_cell(c: dict) -> str:
    text = f"{c['median']:.0f} ({c['max']})"
    if c.get("checked"):
        text += f" [{c['converged']}/{c['checked']} converged]"
    return text


def render_summary(summary: dict) -> str:
    o = summary.get("options", {})
    lines = ["# mocapfill benchmark", "",
             f"Files: {', '.join(Path(f).name for f in summary.get('files', []))}. "
             f"Algorithm {o.get('algorithm')}, lambda {o.get('lam')}, unit {o.get('unit')}, "
             f"{o.get('repetitions')} repetitions, seed {o.get('seed')}; total {summary.get('seconds')} s.", "",
             "## RMSE over the removed entries, normalised units (mean(std) over repetitions)", "",
             "Bold: best in its column and separated from every other method by a paired Student's "
             "t-test at the 5 % level. [x% filled]: the method left the rest of the removed values "
             "unfilled (it says why in `mocapfill repair`); its RMSE is over the filled ones only, and "
             "it does not compete for bold.", ""]
    lines += _table(summary, "rmse", 3, True)
    lines += ["", "## RMSE in data units", ""] + _table(summary, "rmse_units", 1, False)
    lines += _paired_table(summary)
    lines += ["", "## Wall time per fit (s)", ""] + _table(summary, "seconds", 2, False)
    lines += _iterations_table(summary)
    classes = summary.get("classes")
    if classes:
        ratios = summary["ratios"]
        head = ["| method | class | fit | " + " | ".join(f"{100 * r:.0f}%" for r in ratios) + " |",
                "|---|---|---|" + "---:|" * len(ratios)]
        if classes["stl"]:
            lines += ["", "## Single-task (STL) against multi-task (MTL) learning, RMSE per class",
                      "", "Normalised by the joint set's standard deviation, so STL and MTL share one scale "
                      "(thesis Table 6.6).", ""]
            alone = [m for m in summary["methods"] if methods.get(m).independent_sequences]
            if alone:
                lines += [f"{', '.join(alone)} fill each sequence from that sequence alone: fitting a class "
                          "alone gives the same fills, so they are not refitted and STL equals MTL.", ""]
            lines += head
            for m in summary["methods"]:
                for c in classes["names"]:
                    for kind in ("stl", "mtl"):
                        cells = classes[kind].get(m, {}).get(c)
                        if cells:
                            lines.append(f"| {m} | {c} | {kind.upper()} | " + " | ".join(
                                f"{cells[str(r)]['mean']:.3f}({cells[str(r)]['std']:.3f})"
                                if np.isfinite(cells[str(r)]["mean"]) else "n/a (unfilled)" for r in ratios) + " |")
        if classes["knn"]:
            lines += _section(f"Excess {KNN}-NN misclassification of the reconstructed sequences",
                              "Leave-one-out against the complete sequences, minus the error on the complete "
                              "sequences themselves (Appendix A.2.1).", ratios)
            for m, cells in classes["knn"].items():
                lines.append(f"| {m} | " + " | ".join(
                    f"{100 * cells[str(r)]['mean']:.1f}%" if np.isfinite(cells[str(r)]["mean"]) else "n/a"
                    for r in ratios) + " |")
        if classes["sharing"]:
            lines += ["", "Factor sharing between classes (eq. 6.46): " + ", ".join(
                f"`sharing_{m}.png`" for m in classes["sharing"]) + "."]
    return "\n".join(lines) + "\n"


def plot_sharing(matrix: list, names: list[str], method: str, path: Path) -> None:
    """Figure 6.6: similarity 1/d_ij of the absolute loadings between classes, over its maximum."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.array(matrix, dtype=float)
    with np.errstate(divide="ignore"):
        sim = np.where(d > 0, 1.0 / d, np.nan)
    sim = sim / np.nanmax(sim) if np.isfinite(sim).any() else sim
    side = max(3.6, 1.2 + 0.6 * len(names))
    fig, ax = plt.subplots(figsize=(side + 0.6, side), dpi=110)
    image = ax.imshow(sim, cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_yticks(range(len(names)), names)
    ax.set_title(f"factor sharing, {method}")
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    write_png(fig, path)
    plt.close(fig)


def plot_rmse(summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ratios = summary["ratios"]
    many = len(summary["methods"]) > 6
    fig, ax = plt.subplots(figsize=(8.4 if many else 6.4, 4.6), dpi=110)
    # more methods than a colour cycle has colours: colour and marker together tell lines apart
    colours = plt.get_cmap("tab20" if len(summary["methods"]) > 10 else "tab10").colors
    shapes = "osD^vP*Xph<>"
    for i, m in enumerate(summary["methods"]):
        # a point where the method left most removed values unfilled is not drawn (as in the table)
        shown = [summary["cells"]["unfilled"][m][str(r)]["mean"] <= 0.5 for r in ratios]
        means = [summary["cells"]["rmse"][m][str(r)]["mean"] if ok else np.nan for r, ok in zip(ratios, shown)]
        stds = [summary["cells"]["rmse"][m][str(r)]["std"] if ok else np.nan for r, ok in zip(ratios, shown)]
        if not any(shown):
            continue
        ax.errorbar([100 * r for r in ratios], means, yerr=stds, marker=shapes[i % len(shapes)], markersize=5,
                    capsize=3, color=colours[i % len(colours)], label=m)
    ax.set_xlabel("missing data ratio (%)")
    ax.set_ylabel("RMSE (normalised units)")
    ax.set_title("Reconstruction error over the removed entries")
    ax.grid(alpha=0.3)
    if many:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    else:
        ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    write_png(fig, path)
    plt.close(fig)


def write_benchmark(out_dir: Path, table: pd.DataFrame, summary: dict) -> None:
    write_json(out_dir / "summary.json", summary)
    write_text(out_dir / "summary.md", render_summary(summary))
    plot_rmse(summary, out_dir / "rmse_vs_ratio.png")
    for method, matrix in (summary.get("classes") or {}).get("sharing", {}).items():
        plot_sharing(matrix, summary["classes"]["names"], method, out_dir / f"sharing_{method}.png")


def provenance(method_names: list[str] | None = None) -> list[str]:
    """Markdown lines saying what produced a measured result: mocapfill's version and commit (with
    `+changes` when the code in the work tree differs from it), the versions of the methods involved, the
    machine and the date."""
    import datetime
    import platform
    import subprocess

    from . import __version__, methods
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10).stdout.strip() or "unknown"
        # only the code counts: a benchmark rewriting its own docs/results file is not a change
        # to what produced the result
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "mocapfill",
                                "benchmarks", "pyproject.toml"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        commit += "+changes" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), cpu)
    except OSError:
        pass
    names = method_names if method_names is not None else methods.names()
    versions = ", ".join(f"{n} {methods.get(n).version}" for n in names) or "none (no method is fitted)"
    return [f"- mocapfill {__version__}, commit {commit}",
            f"- method versions: {versions}",
            f"- machine: {cpu}, {os.cpu_count()} cores; Python {platform.python_version()}",
            f"- date: {datetime.date.today().isoformat()}"]


def write_result(out_dir, title: str, script: str, argv: list[str], made_by: list[str], body: list[str]) -> None:
    """docs/results/<experiment>/summary.md of a benchmark script: the title, the command that
    made it, its provenance lines and the body it printed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command = f"python benchmarks/{script} " + " ".join(argv)
    write_text(out / "summary.md", "\n".join([f"# {title}", "", "```", command.strip(), "```", "", *made_by, "",
                                              *body, ""]))
