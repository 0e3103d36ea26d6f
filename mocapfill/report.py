"""Statistics, tables and plots of benchmark results."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import methods
from .outputs import write_json, write_png, write_text
from .recording import Recording, runs_of_true

if TYPE_CHECKING:  # pandas and scipy.stats take 1-3 s to import: a repair needs neither
    import pandas as pd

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
                from scipy import stats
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
    params = "; ".join(f"{m}: " + ", ".join(f"{k}={v}" for k, v in kv.items()) for m, kv in o.get("params", {}).items())
    lines = ["# mocapfill benchmark", "", *summary.get("made_by", []),
             *([f"- parameters: {params}"] if params else []), "",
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
            params = summary.get("options", {}).get("params", {})
            alone = [m for m in summary["methods"] if methods.get(m).from_params(params.get(m)).independent_sequences]
            if alone:
                verb = "fills" if len(alone) == 1 else "fill"
                lines += [f"{', '.join(alone)} {verb} each sequence from that sequence alone: fitting a class "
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
    cpu = _cpu(platform.processor() or platform.machine())
    names = method_names if method_names is not None else methods.names()
    versions = ", ".join(f"{n} {methods.get(n).version}" for n in names) or "none (no method is fitted)"
    return [f"- mocapfill {__version__}, commit {commit}",
            f"- method versions: {versions}",
            f"- machine: {cpu}, {os.cpu_count()} cores; Python {platform.python_version()}",
            f"- date: {datetime.date.today().isoformat()}"]


def _cpu(fallback: str, cpuinfo: str = "/proc/cpuinfo") -> str:
    """The processor as /proc/cpuinfo names it, with its family, model and widest vector unit:
    the VMs this project runs on all say "AMD EPYC", and one of them did the same floating-point
    work 3 x faster than another (docs/results/repair-speed)."""
    try:
        with open(cpuinfo) as handle:
            first = handle.read().split("\n\n")[0]  # the first processor's block
    except OSError:
        return fallback
    fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in first.splitlines() if ":" in line)}
    flags = fields.get("flags", "").split()
    vector = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2")) if flag in flags), None)
    details = [f"family {fields['cpu family']} model {fields['model']}"] if "cpu family" in fields and "model" in fields else []
    details += [vector] if vector else []
    name = fields.get("model name", fallback)
    return f"{name} ({', '.join(details)})" if details else name


def write_result(out_dir, title: str, script: str, argv: list[str], made_by: list[str], body: list[str]) -> None:
    """docs/results/<experiment>/summary.md of a benchmark script: the title, the command that
    made it, its provenance lines and the body it printed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command = f"python benchmarks/{script} " + " ".join(argv)
    write_text(out / "summary.md", "\n".join([f"# {title}", "", "```", command.strip(), "```", "", *made_by, "",
                                              *body, ""]))


# ---- the repair report: report.md, the estimate as printed, the per-file plot

def estimate_text(result: dict) -> str:
    """The --validate estimate of a file's report entry, as printed ('12.3 mm'), or ''."""
    check = result.get("validation") or {}
    if check.get("by_units"):
        return "; ".join(f"{part['rmse']:.4g} {units}".strip() for units, part in check["by_units"].items()
                         if part["rmse"] is not None)
    return f"{check['rmse']:.4g} {check['units']}".strip() if check.get("rmse") is not None else ""


def bin_estimate(validation: dict | None, label: str) -> str:
    """The --validate RMSE of one gap-length bin as printed ('' when there is none)."""
    check = validation or {}
    if check.get("by_units"):
        return "; ".join(f"{part['bins'][label]:.4g} {units}".strip() for units, part in check["by_units"].items()
                         if part["bins"].get(label) is not None)
    value = check.get("bins", {}).get(label)
    return "" if value is None else f"{value:.4g}"


def plot_gaps(recording: Recording, markers: int = 3) -> list[tuple[int, tuple[int, int]]]:
    """The gaps a repair plot shows, one per unit (marker or BVH joint): among the gaps with data
    on both sides, the one of the file's median length, then its 90th percentile, then its
    longest (the file's typical gaps, and its hardest), each from a unit not shown yet. A gap
    reaching the trial's start or end (an extrapolation, not a typical fill) is shown only when a
    file has no other."""
    missing = np.isnan(recording.original if recording.original is not None else recording.values)
    interior, edge = [], []
    for g, cols in enumerate(recording.unit_groups("marker")):
        for a, b in runs_of_true(missing[:, cols].any(axis=1)):
            (interior if a > 0 and b < recording.frames else edge).append((g, (a, b)))
    pool = sorted(interior or edge, key=lambda item: item[1][1] - item[1][0])
    if not pool:
        return []
    lengths = [b - a for _, (a, b) in pool]
    chosen: list[tuple[int, tuple[int, int]]] = []
    for q in [0.5, 0.9, 1.0][:markers] + [1.0] * max(0, markers - 3):
        target = lengths[int(np.floor(q * (len(pool) - 1)))]
        free = [item for item in pool if item[0] not in {g for g, _ in chosen}]
        if not free:
            break
        chosen.append(min(free, key=lambda item: (abs((item[1][1] - item[1][0]) - target), -item[1][0])))
    return chosen


def plot_repair(recording: Recording, values: np.ndarray, sd: np.ndarray | None, path: Path, markers: int = 3) -> None:
    """Up to three filled gaps (plot_gaps), each around its gap (shaded): every coordinate as its change
    from the frame before the gap, so that a few-mm band stays visible on a 2-m trial; observed
    in colour (X, Y, Z), filled in black, +-2 sd in grey where the method gives one."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    missing = np.isnan(recording.original if recording.original is not None else recording.values)
    groups = recording.unit_groups("marker")
    names = recording.unit_names
    units_of = {}
    for units, cols in recording.quantities():
        units_of.update({int(c): "BVH units" if units == "bvh" else units for c in cols})
    shown = plot_gaps(recording, markers) or [(0, (0, recording.frames))]
    rate = recording.rate or 1.0
    fig, axes = plt.subplots(len(shown), 1, figsize=(8, 2.6 * len(shown)), dpi=100, squeeze=False)
    for ax, (g, (a, b)) in zip(axes[:, 0], shown):
        pad = max(b - a, int(round(0.5 * rate)))
        lo, hi = max(0, a - pad), min(recording.frames, b + pad)
        t = np.arange(lo, hi) / rate
        ax.axvspan(a / rate, (b - 1) / rate, color="0.92", lw=0)  # the gap shown
        colours = ("tab:blue", "tab:orange", "tab:green")
        axis_names = ("X", "Y", "Z") if recording.kind == "markers" or recording.marker_columns else None
        for k, (c, colour) in enumerate(zip(groups[g], colours * (len(groups[g]) // 3 + 1))):
            column = values[lo:hi, c]
            base = values[a - 1, c] if a > 0 else values[b, c] if b < recording.frames else 0.0
            gap = missing[lo:hi, c]
            label = axis_names[k] if axis_names and len(groups[g]) == 3 else recording.labels[c]
            ax.plot(t, np.where(gap, np.nan, column - base), color=colour, lw=1.2, label=label)
            joined = gap.copy()  # the fill drawn from the observed frame on each side: a seam shows as a step
            joined[1:] |= gap[:-1]
            joined[:-1] |= gap[1:]
            ax.plot(t, np.where(joined, column - base, np.nan), color="black", lw=1.0)
            if sd is not None:
                band = np.where(gap, sd[lo:hi, c], np.nan)
                ax.fill_between(t, column - base - 2 * band, column - base + 2 * band, color="grey", alpha=0.35, lw=0)
        filled = int(missing[:, groups[g]].any(axis=1).sum())
        ax.set_title(f"{names[g]}: a gap of {b - a} frames at {a / rate:.2f} s ({filled} frames filled in the file)",
                     fontsize="small", loc="left")
        ax.set_ylabel(f"change ({units_of.get(int(groups[g][0]), recording.units) or 'value'})", fontsize="small")
        ax.legend(fontsize="x-small", loc="upper right", ncol=len(groups[g]) if len(groups[g]) <= 6 else 6)
        ax.set_xlabel("time (s)" if recording.rate else "frame", fontsize="small")
    fig.suptitle(f"{Path(recording.path).name}: observed (colour), filled (black)"
                 + (", +-2 sd (grey)" if sd is not None else "") + "; each coordinate from its value before the gap",
                 fontsize="small")
    fig.tight_layout()
    try:
        write_png(fig, path)
    finally:
        plt.close(fig)


def render_markdown(report: dict) -> str:
    lines = ["# mocapfill repair report", "",
             f"Method `{report['method']}`, seed {report['seed']}, {report['succeeded']} repaired, "
             f"{report['failed']} failed, {report['seconds']} s.", "",
             "| input | output | frames | missing before | filled | left missing | estimated RMSE | status |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for f in report["files"]:
        status = "ok" if f["status"] == "ok" else f"failed: {f['error']}"
        if f.get("note"):
            status += f" ({f['note']})"
        if f.get("unfilled"):
            status += "; unfilled frames: " + ", ".join(f"{k} {v}" for k, v in f["unfilled"].items())
        out = Path(f["output"]).name if f["output"] else ""
        estimate = estimate_text(f)
        lines.append(f"| {f['input']} | {out} | {f['frames']} | {f['missing_before']} | {f['filled']} | "
                     f"{f['left_missing']} | {estimate} | {status} |")
    binned = [f for f in report["files"] if f.get("bins") and any(b["missing"] for b in f["bins"].values())]
    if binned:
        lines += ["", "## Gaps by length", "",
                  "| input | gap length (frames) | gaps | values missing | filled | mean sd | validation RMSE |",
                  "|---|---|---:|---:|---:|---:|---:|"]
        for f in binned:
            for label, b in f["bins"].items():
                check = bin_estimate(f.get("validation"), label)
                if b["missing"] or check:
                    sd = "" if b["mean_sd"] is None else f"{b['mean_sd']:.4g}"
                    if b.get("mean_sd_by_units"):
                        sd = "; ".join(f"{v:.4g} {u}" for u, v in b["mean_sd_by_units"].items() if v is not None)
                    lines.append(f"| {Path(f['input']).name} | {label} | {b['gaps']} | {b['missing']} | {b['filled']} | "
                                 f"{sd} | {check} |")
    if any(f.get("validation") for f in report["files"]):
        lines += ["", "Estimated RMSE: the error of the fills of about 3 % of the observed values, hidden from the "
                  "fit in gap-shaped segments (`--validate`); per marker in report.json."]
    plots = [f for f in report["files"] if f.get("plot")]
    if plots:
        lines += ["", "## The most-repaired markers of each file", ""]
        for f in plots:
            lines += [f"### {Path(f['input']).name}", "", f"![{Path(f['plot']).name}]({Path(f['plot']).name})", ""]
    return "\n".join(lines) + "\n"
