"""HTML report of evaluation results: ``bolttwin report DIR [DIR ...] [--out FILE]``.

Reads ``results.parquet`` (and ``trajectories.parquet``) of one or more
``bolttwin evaluate`` folders and writes one self-contained HTML file (every plot embedded
as a base64 PNG, inline CSS, no external resources; default ``DIR/report/report.html`` of
the first folder) plus the PNGs in the first folder's ``report/``:

* success rate per scenario and policy with 95 % Wilson confidence intervals;
* outcomes (success, jam, socket slip, time limit, plant error) per scenario;
* steps-to-seat distribution of the successful episodes;
* final true errors against each scenario's success region (tilt: the box
  ``|theta_xz|, |theta_yz| <= tilt_tol_deg``; offset: the circle ``radial <= offset_tol_mm``);
* example trajectories of theta and S per step, with the tolerance bands;
* the failure envelope: outcome over the initial error space (initial max |tilt| against
  initial radial offset);
* tables comparing the policies (success rate with CI, mean moves, mean final errors, jam
  and false-accept rate), overall and per scenario.

A policy that appears in several folders is labelled ``policy [folder]``: the folder's name,
or as much of its path as tells two folders of that name apart; where the
results hold both acceptance rules (``bolttwin evaluate --acceptance both``) each policy
is shown under each, ``policy (true-state acceptance)`` and ``policy (measured
acceptance)``; the sources list names what each policy was (built-in controller or the
run folder and model it was loaded from). An inline
script counts, after ``load``, the ``<img>`` elements that are ``complete`` with a
``naturalWidth > 0`` and writes the count to ``document.body.dataset.loaded`` (the browser
test checks that every plot decoded).
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from agent.runfiles import read_json_object, write_bytes, write_text

if TYPE_CHECKING:  # matplotlib is imported when plotting: `bolttwin --help` stays quick
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054
OUTCOMES = ("success", "jam", "socket_slip", "false_accept", "time_limit", "plant_error",
            "worker_crash")
OUTCOME_COLOURS = {"success": "#2ca02c", "jam": "#d62728", "socket_slip": "#ff7f0e",
                   "false_accept": "#e377c2", "time_limit": "#7f7f7f",
                   "plant_error": "#9467bd", "worker_crash": "#8c564b"}
DPI = 100
MAX_EXAMPLES = 6


ACCEPTANCE_NAMES = {"true_state": "true-state acceptance", "measured": "measured acceptance"}


class ReportError(ValueError):
    """A folder that holds no usable evaluation results."""


# --------------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (NaNs for ``n == 0``)."""
    if n <= 0:
        return math.nan, math.nan
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def outcome(results: pd.DataFrame) -> pd.Series:
    """``success`` or the failure reason of each episode."""
    failure = results["failure"].astype(object).where(results["failure"].notna(), "time_limit")
    return failure.where(~results["success"].astype(bool), "success").astype(str)


def compare(results: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    """Per group: episodes, success rate and its CI, steps, final errors, jam rate, the
    share of episodes whose stage reached its travel limit and the most travel any episode
    used."""
    rows = []
    for key, g in results.groupby(list(by), sort=False):
        n, k = len(g), int(g["success"].sum())
        lo, hi = wilson_interval(k, n)
        seated = g.loc[g["success"].astype(bool), "steps"]
        rows.append({**dict(zip(by, key if isinstance(key, tuple) else (key,), strict=True)),
                     "episodes": n, "success_rate": k / n, "ci_low": lo, "ci_high": hi,
                     "mean_steps": g["steps"].mean(),
                     "mean_steps_to_seat": seated.mean() if len(seated) else math.nan,
                     "mean_final_tilt_deg": g["final_tilt_max_deg"].mean(),
                     "mean_final_offset_mm": g["final_offset_radial_mm"].mean(),
                     "jam_rate": g["jam"].astype(bool).mean(),
                     "false_accept_rate": (g["false_accept"].astype(bool).mean()
                                           if "false_accept" in g else 0.0),
                     # (results written before the column existed: unknown)
                     "travel_limited_rate": ((g["travel_limited_moves"] > 0).mean()
                                             if "travel_limited_moves" in g else math.nan),
                     **_travel_used(g),
                     "mean_peak_force_n": g["peak_wall_force_n"].mean()})
    return pd.DataFrame(rows)


def _travel_used(g: pd.DataFrame) -> dict[str, float]:
    """The stage travel a group's episodes used (95th percentile, largest; mm) and the
    group's travel limits (smallest, largest; NaN for results written before the columns
    existed)."""
    used = g["peak_shaft_set_mm"] if "peak_shaft_set_mm" in g else pd.Series(dtype=float)
    limit = g["shaft_travel_max_mm"] if "shaft_travel_max_mm" in g else pd.Series(dtype=float)
    return {"p95_shaft_set_mm": used.quantile(0.95) if len(used) else math.nan,
            "max_shaft_set_mm": used.max() if len(used) else math.nan,
            "travel_min_mm": limit.min() if len(limit) else math.nan,
            "travel_max_mm": limit.max() if len(limit) else math.nan}


# --------------------------------------------------------------------------- inputs
@dataclass
class ReportData:
    results: pd.DataFrame
    trajectories: pd.DataFrame
    sources: list[Path]
    manifests: list[dict[str, Any]] = field(default_factory=list)
    """Each folder's ``evaluation.json`` (what every policy was), ``{}`` if absent."""

    @property
    def labels(self) -> list[str]:
        return list(dict.fromkeys(self.results["label"]))

    @property
    def policies(self) -> list[str]:
        """The policies, each once (``labels`` has one per policy and acceptance rule)."""
        return list(dict.fromkeys(self.results["policy_label"]))

    @property
    def scenarios(self) -> list[str]:
        return list(dict.fromkeys(self.results["scenario"]))


def _read(path: Path, what: str) -> pd.DataFrame:
    try:
        return pd.read_parquet(path)
    except FileNotFoundError:
        raise ReportError(f"{path}: not found; expected the {what} of a bolttwin evaluate "
                          "run (bolttwin evaluate --out DIR)") from None
    except Exception as err:  # pyarrow raises many kinds for a broken file
        raise ReportError(f"{path}: unreadable {what} ({err}); expected the Parquet file "
                          "bolttwin evaluate writes") from None


def _folder_tags(dirs: Sequence[Path]) -> list[str]:
    """A name per folder, told apart: the folder's name, or as many of its last path parts
    as it takes (``runs/a/eval`` and ``runs/b/eval``: ``a/eval``, ``b/eval``); a folder whose
    name no other shares keeps its name alone."""
    parts = [Path(d).resolve().parts for d in dirs]

    def tail(p: tuple[str, ...], n: int) -> str:
        return str(PurePath(*p[-n:]))

    tags = []
    for p in parts:  # the shortest tail no other folder has (repeats are refused before)
        n = next(n for n in range(1, len(p) + 1)
                 if all(tail(q, n) != tail(p, n) for q in parts if q != p))
        tags.append(tail(p, n))
    return tags


def _labels(frames: Sequence[pd.DataFrame], dirs: Sequence[Path]) -> list[dict[str, str]]:
    """Per folder: policy -> label; a policy in several folders gets the folder's tag."""
    seen: dict[str, int] = {}
    for frame in frames:
        for policy in frame["policy"].unique():
            seen[policy] = seen.get(policy, 0) + 1
    return [{p: (f"{p} [{tag}]" if seen[p] > 1 else str(p)) for p in f["policy"].unique()}
            for f, tag in zip(frames, _folder_tags(dirs), strict=True)]


def load_report_data(dirs: Sequence[Path]) -> ReportData:
    """Results and trajectories of the folders, with a ``label`` column per policy."""
    if not dirs:
        raise ReportError("no result folder given; expected DIR [DIR ...]")
    resolved = [Path(d).resolve() for d in dirs]
    repeated = next((d for i, d in enumerate(dirs) if resolved[i] in resolved[:i]), None)
    if repeated is not None:  # its episodes would count twice
        raise ReportError(f"{repeated}: given twice; expected each result folder once")
    results = [_read(Path(d) / "results.parquet", "results") for d in dirs]
    for d, frame in zip(dirs, results, strict=True):
        required = {"policy", "scenario", "episode_id", "success", "steps", "failure"}
        missing = required - set(frame.columns)
        if frame.empty or missing:
            raise ReportError(f"{Path(d) / 'results.parquet'}: "
                              + (f"lacks column(s) {', '.join(sorted(missing))}" if missing
                                 else "has no episodes")
                              + "; expected the results of bolttwin evaluate")
    labels = _labels(results, [Path(d) for d in dirs])
    manifests = [read_json_object(Path(d) / "evaluation.json") for d in dirs]
    scenario_names = _scenario_names(results, manifests, [Path(d) for d in dirs])
    modes = {m for f in results for m in (f["acceptance"].unique() if "acceptance" in f
                                           else ["true_state"])}
    trajectories = []
    for i, (d, frame, names) in enumerate(zip(dirs, results, labels, strict=True)):
        frame["scenario"] = frame["scenario"].map(scenario_names[i])
        frame["label"], frame["source"] = frame["policy"].map(names), i
        frame["policy_label"] = frame["label"]
        if len(modes) > 1:  # both acceptance rules: a label per policy and rule
            frame["label"] = frame["label"] + " (" + frame["acceptance"].map(
                ACCEPTANCE_NAMES).fillna(frame["acceptance"]) + ")"
        path = Path(d) / "trajectories.parquet"
        if path.is_file():
            traj = _read(path, "trajectories")
            policy = frame.set_index("episode_id")["label"]
            traj["label"], traj["source"] = traj["episode_id"].map(policy), i
            traj["scenario"] = traj["scenario"].map(scenario_names[i]).fillna(traj["scenario"])
            trajectories.append(traj)
    merged = pd.concat(results, ignore_index=True)
    merged["outcome"] = outcome(merged)
    traj_all = pd.concat(trajectories, ignore_index=True) if trajectories else pd.DataFrame()
    return ReportData(merged, traj_all, [Path(d) for d in dirs], manifests)


def _scenario_names(frames: Sequence[pd.DataFrame], manifests: Sequence[dict[str, Any]],
                    dirs: Sequence[Path]) -> list[dict[str, str]]:
    """Per folder: scenario name -> the report's name for it. Two folders whose scenarios
    share a ``name`` but not their file's contents (the manifest's sha256; the file's path
    where a folder has no manifest) are two scenarios: each gets its folder's tag, so their
    episodes, tolerances and rates stay apart (they used to merge into one scenario drawn
    with the first one's tolerance)."""
    versions: list[dict[str, str]] = []
    for frame, manifest in zip(frames, manifests, strict=True):
        entries = (manifest.get("scenarios") or {}).values()
        digest = {e.get("file"): e.get("sha256") for e in entries if isinstance(e, dict)}
        pairs = frame[["scenario", "scenario_file"]].drop_duplicates() \
            if "scenario_file" in frame else frame[["scenario"]].assign(scenario_file="")
        versions.append({name: str(digest.get(file) or f"file:{file}")
                         for name, file in pairs.itertuples(index=False)})
    kinds: dict[str, set[str]] = {}
    for version in versions:
        for name, v in version.items():
            kinds.setdefault(name, set()).add(v)
    return [{name: name if len(kinds[name]) == 1 else f"{name} [{tag}]" for name in version}
            for version, tag in zip(versions, _folder_tags(dirs), strict=True)]


# --------------------------------------------------------------------------- plots
def _figure(width: float, height: float) -> Figure:
    """A figure on the Agg canvas (no pyplot, no global backend state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _colours(labels: Sequence[str]) -> dict[str, str]:
    cycle = [f"C{i % 10}" for i in range(len(labels))]
    return dict(zip(labels, cycle, strict=True))


def plot_success_rate(data: ReportData) -> Figure:
    """Grouped bars: success rate per scenario and policy, Wilson 95 % CI whiskers."""
    table = compare(data.results, ["scenario", "label"])
    labels, scenarios = data.labels, data.scenarios
    # a readable bar per policy, the legend beside the axes; wide libraries stay on a page
    per_group = 0.3 * max(1, len(labels)) + 0.6
    fig = _figure(min(16.0, max(6.0, per_group * len(scenarios) + 3.0)), 4.6)
    ax = fig.add_subplot()
    width = 0.8 / len(labels)
    colours = _colours(labels)
    for j, label in enumerate(labels):
        rows = table[table["label"] == label].set_index("scenario").reindex(scenarios)
        x = np.arange(len(scenarios)) + (j - (len(labels) - 1) / 2) * width
        rate = rows["success_rate"].to_numpy(dtype=float)
        err = np.clip(np.vstack([rate - rows["ci_low"], rows["ci_high"] - rate]), 0, None)
        ax.bar(x, rate, width, color=colours[label], label=label, yerr=err, capsize=3)
        for xi, r, n in zip(x, rate, rows["episodes"], strict=True):
            if not math.isnan(r):
                ax.text(xi, 0.02, f"n={int(n)}", ha="center", va="bottom", fontsize=7,
                        rotation=90, color="white" if r > 0.15 else "black")
    ax.set_xticks(np.arange(len(scenarios)), scenarios, rotation=20, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95 % Wilson CI)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.grid(axis="y", alpha=0.3)
    return fig


def plot_outcomes(data: ReportData) -> Figure:
    """Stacked horizontal bars: share of each outcome per scenario and policy, one row each
    (grouped by scenario, top to bottom), so that the labels stay readable with many."""
    order = {name: i for i, name in enumerate(data.scenarios)}
    rank = {label: i for i, label in enumerate(data.labels)}
    groups = sorted(data.results.groupby(["scenario", "label"], sort=False),
                    key=lambda g: (order[g[0][0]], rank[g[0][1]]))
    fig = _figure(9.0, max(2.5, 0.28 * len(groups) + 1.2))
    ax = fig.add_subplot()
    rows = np.arange(len(groups))
    left = np.zeros(len(groups))
    for name in OUTCOMES:
        share = np.array([(g["outcome"] == name).mean() for _, g in groups])
        if share.any():
            ax.barh(rows, share, 0.75, left=left, label=name, color=OUTCOME_COLOURS[name])
            left += share
    ax.set_yticks(rows, [f"{s} · {lab}" for (s, lab), _ in groups], fontsize=7)
    ax.invert_yaxis()  # the first scenario on top
    ax.set_xlabel("share of episodes")
    ax.set_xlim(0, 1)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1, 1))
    return fig


def plot_steps(data: ReportData) -> Figure:
    """Histogram of the steps to seat of the successful episodes, per policy."""
    fig = _figure(7.0, 4.0)
    ax = fig.add_subplot()
    top = int(data.results["steps"].max())
    bins = np.arange(0.5, top + 1.5, max(1, top // 40))
    colours = _colours(data.labels)
    for label in data.labels:
        seated = data.results[(data.results["label"] == label) & data.results["success"]]
        ax.hist(seated["steps"], bins=bins, histtype="step", linewidth=2,
                color=colours[label], label=f"{label} ({len(seated)} seated)")
    if not data.results["success"].any():
        ax.text(0.5, 0.5, "no episode seated", transform=ax.transAxes, ha="center")
    ax.set_xlabel("moves to seat")
    ax.set_ylabel("episodes")
    ax.legend(fontsize=8)
    return fig


def _scatter_final(ax: Axes, rows: pd.DataFrame, x: str, y: str, colours: dict[str, str]
                   ) -> None:
    for label, g in rows.groupby("label", sort=False):
        ax.scatter(g[x], g[y], s=12, alpha=0.7, color=colours[str(label)], label=str(label),
                   marker="o", edgecolors="none")
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")


def plot_final_errors(data: ReportData) -> Figure:
    """Final true tilt and offset per scenario against its success region."""
    from matplotlib.patches import Circle, Rectangle

    scenarios, colours = data.scenarios, _colours(data.labels)
    fig = _figure(3.0 * len(scenarios) + 1, 6.2)
    axes = fig.subplots(2, len(scenarios), squeeze=False)
    for j, name in enumerate(scenarios):
        rows = data.results[data.results["scenario"] == name]
        tilt, offset = float(rows["tilt_tol_deg"].iloc[0]), float(rows["offset_tol_mm"].iloc[0])
        top, bottom = axes[0, j], axes[1, j]
        top.add_patch(Rectangle((-tilt, -tilt), 2 * tilt, 2 * tilt, fill=False, color="k",
                                lw=1.2, ls="--", label=f"tolerance ±{tilt:g}°"))
        _scatter_final(top, rows, "final_theta_xz_deg", "final_theta_yz_deg", colours)
        top.set(title=name, xlabel="final θxz (deg)", ylabel="final θyz (deg)")
        bottom.add_patch(Circle((0, 0), offset, fill=False, color="k", lw=1.2, ls="--",
                                label=f"tolerance {offset:g} mm"))
        _scatter_final(bottom, rows, "final_s_x_mm", "final_s_y_mm", colours)
        bottom.set(xlabel="final Sx (mm)", ylabel="final Sy (mm)")
        for ax in (top, bottom):
            ax.autoscale_view()
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    return fig


def pick_examples(results: pd.DataFrame, limit: int = MAX_EXAMPLES) -> pd.DataFrame:
    """A few episodes to show: per policy, the first success and the first failure of
    each scenario in turn, up to ``limit`` in all."""
    picked: list[Any] = []
    per_label = max(1, limit // max(1, results["label"].nunique()))
    for _, g in results.groupby("label", sort=False):
        candidates = [s.index[0] for _, s in g.groupby(["scenario", "success"], sort=False)]
        candidates.sort(key=lambda i: (not results.loc[i, "success"], i))
        successes = [i for i in candidates if results.loc[i, "success"]]
        failures = [i for i in candidates if not results.loc[i, "success"]]
        mixed = [i for pair in zip(successes, failures, strict=False) for i in pair]
        mixed += [i for i in candidates if i not in mixed]
        picked += mixed[:per_label]
    return results.loc[picked[:limit]]


def plot_trajectories(data: ReportData) -> Figure:
    """theta and S per step of a few example episodes, with the tolerance bands."""
    examples = pick_examples(data.results) if not data.trajectories.empty else pd.DataFrame()
    n = max(1, len(examples))
    fig = _figure(3.2 * n + 0.5, 5.6)
    axes = fig.subplots(2, n, squeeze=False, sharex="col")
    if examples.empty:
        axes[0, 0].text(0.5, 0.5, "no trajectories.parquet", ha="center",
                        transform=axes[0, 0].transAxes)
        return fig
    traj = data.trajectories.set_index(["source", "episode_id"]).sort_index()
    for j, (_, ep) in enumerate(examples.iterrows()):
        steps = traj.loc[(ep["source"], ep["episode_id"])]
        top, bottom = axes[0, j], axes[1, j]
        tilt, offset = float(ep["tilt_tol_deg"]), float(ep["offset_tol_mm"])
        top.axhspan(-tilt, tilt, color="#2ca02c", alpha=0.12)
        bottom.axhspan(-offset, offset, color="#2ca02c", alpha=0.12)
        top.plot(steps["step"], steps["theta_xz_deg"], "-o", ms=2, label="θxz")
        top.plot(steps["step"], steps["theta_yz_deg"], "-o", ms=2, label="θyz")
        bottom.plot(steps["step"], steps["s_x_mm"], "-o", ms=2, label="Sx")
        bottom.plot(steps["step"], steps["s_y_mm"], "-o", ms=2, label="Sy")
        top.set_title(f"{ep['label']} · {ep['scenario']}\nepisode {ep['episode']} "
                      f"({ep['outcome']})", fontsize=8)
        top.set_ylabel("tilt (deg)")
        bottom.set(xlabel="step", ylabel="offset (mm)")
        for ax in (top, bottom):
            ax.axhline(0, color="0.6", lw=0.5)
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    return fig


def plot_envelope(data: ReportData) -> Figure:
    """Outcome over initial max |tilt| and initial radial offset, policy x scenario."""
    labels, scenarios = data.labels, data.scenarios
    fig = _figure(2.8 * len(scenarios) + 1.5, 2.6 * len(labels) + 0.6)
    axes = fig.subplots(len(labels), len(scenarios), squeeze=False, sharex="col",
                        sharey="col")
    for i, label in enumerate(labels):
        for j, name in enumerate(scenarios):
            ax = axes[i, j]
            rows = data.results[(data.results["label"] == label)
                                & (data.results["scenario"] == name)]
            for kind in OUTCOMES:
                g = rows[rows["outcome"] == kind]
                if len(g):
                    ax.scatter(g["init_tilt_max_deg"], g["init_offset_radial_mm"], s=14,
                               color=OUTCOME_COLOURS[kind], label=kind,
                               marker="o" if kind == "success" else "x")
            ax.set_title(f"{label} · {name}", fontsize=8)
            ax.tick_params(labelsize=7)
            if rows.empty:  # a policy of another folder: it did not play this scenario
                ax.text(0.5, 0.5, "not evaluated here", ha="center", va="center",
                        transform=ax.transAxes, fontsize=7, color="0.5")
            if i == len(labels) - 1:
                ax.set_xlabel("initial max |θ| (deg)", fontsize=8)
            if j == 0:
                ax.set_ylabel("initial radial S (mm)", fontsize=8)
    for j, name in enumerate(scenarios):  # each column's limits from all of its episodes
        rows = data.results[data.results["scenario"] == name]  # (an empty panel fixed 0-1)
        top = [float(rows[c].max()) if len(rows) else 1.0
               for c in ("init_tilt_max_deg", "init_offset_radial_mm")]
        axes[0, j].set_xlim(0, 1.05 * top[0] or 1.0)
        axes[0, j].set_ylim(0, 1.05 * top[1] or 1.0)
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(name, handle)
    fig.legend(handles.values(), handles.keys(), loc="outside right upper", fontsize=8)
    return fig


#: (file stem, heading, caption, plot) in report order.
PLOTS: tuple[tuple[str, str, str, Callable[[ReportData], Figure]], ...] = (
    ("success_rate", "Success rate per scenario",
     "Share of episodes seated within tolerance; whiskers: 95 % Wilson score interval.",
     plot_success_rate),
    ("outcomes", "Outcomes", "How each episode ended: success, jam (hole-wall force above "
     "the limit), socket slip, false accept (measured acceptance of a pose out of "
     "tolerance), time limit, plant error.", plot_outcomes),
    ("steps_to_seat", "Moves to seat", "Shaft moves (environment steps) until the episode "
     "ended as corrected (successful episodes only).", plot_steps),
    ("final_errors", "Final error against tolerance", "Final true posture per episode; "
     "dashed: the scenario's success region (tilt: both angles within the box; offset: "
     "radial offset within the circle).", plot_final_errors),
    ("trajectories", "Example trajectories", "True θ and S per step of a few episodes "
     "(first success and first failure per scenario); green band: tolerance.",
     plot_trajectories),
    ("failure_envelope", "Failure envelope", "Outcome over the initial error space: "
     "initial max(|θxz|, |θyz|) against initial radial head offset.", plot_envelope),
)


def render_png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


# --------------------------------------------------------------------------- HTML
CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1400px;
       color: #222; padding: 0 1em; }
h1 { margin-bottom: 0.2em; } h2 { margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
td { white-space: nowrap; }
th { background: #f3f3f3; } td.text { text-align: left; }
figure { margin: 0.5em 0; } figure img { max-width: 100%; height: auto; }
figcaption { color: #555; font-size: 0.9em; }
.meta { color: #555; }
"""
#: Counts the decoded images after load (the browser test reads ``data-loaded``).
LOAD_SCRIPT = """
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  document.body.dataset.images = String(images.length);
  document.body.dataset.loaded = String(images.filter(function (img) {
    return img.complete && img.naturalWidth > 0;
  }).length);
});
"""

TABLE_COLUMNS = (
    ("episodes", "episodes", "{:d}"), ("success_rate", "success", "{:.1%}"),
    ("ci", "95 % CI", "{}"), ("mean_steps", "mean moves", "{:.1f}"),
    ("mean_steps_to_seat", "mean moves to seat", "{:.1f}"),
    ("mean_final_tilt_deg", "mean final max |θ| (deg)", "{:.3f}"),
    ("mean_final_offset_mm", "mean final radial S (mm)", "{:.3f}"),
    ("jam_rate", "jam rate", "{:.1%}"), ("false_accept_rate", "false accepts", "{:.1%}"),
    ("travel_limited_rate", "at the travel limit", "{:.1%}"),
    ("travel", "stage travel used: 95th pct / max, of the limit (mm)", "{}"),
    ("mean_peak_force_n", "mean peak wall force (N)", "{:.1f}"),
)


def _cell(value: Any, fmt: str) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "–"
    return fmt.format(int(value) if fmt == "{:d}" else value)


def _travel_cell(row: pd.Series) -> str:
    """"p95 / max of limit" (a range where the group's scenarios differ), "–" if unknown."""
    if math.isnan(row.get("max_shaft_set_mm", math.nan)):
        return "–"
    lo, hi = row.get("travel_min_mm", math.nan), row.get("travel_max_mm", math.nan)
    limit = "?" if math.isnan(lo) else f"{lo:.2f}" if lo == hi else f"{lo:.2f}–{hi:.2f}"
    return f"{row['p95_shaft_set_mm']:.2f} / {row['max_shaft_set_mm']:.2f} of {limit}"


def html_table(table: pd.DataFrame, keys: Sequence[tuple[str, str]]) -> str:
    """``compare`` output as an HTML table; ``keys``: (column, heading) text columns."""
    table = table.assign(ci=[f"{lo:.1%} – {hi:.1%}" for lo, hi
                             in zip(table["ci_low"], table["ci_high"], strict=True)])
    table = table.assign(travel=[_travel_cell(r) for _, r in table.iterrows()])
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h in keys)
    head += "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in TABLE_COLUMNS)
    body = []
    for _, row in table.iterrows():
        cells = "".join(f'<td class="text">{html.escape(str(row[c]))}</td>' for c, _ in keys)
        cells += "".join(f"<td>{html.escape(_cell(row[c], f))}</td>" for c, _, f in TABLE_COLUMNS)
        body.append(f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _sources_html(data: ReportData) -> str:
    items = []
    for i, path in enumerate(data.sources):
        rows = data.results[data.results["source"] == i]
        plants = ", ".join(sorted(map(str, rows["plant"].unique()))) if "plant" in rows else "?"
        policies = (data.manifests[i].get("policies") or {}) if i < len(data.manifests) else {}
        what = "; ".join(f"{html.escape(str(k))} = <code>{html.escape(_artefact(v.get('spec')))}"
                         f"</code> ({html.escape(str(v.get('fingerprint')))})"
                         for k, v in policies.items() if isinstance(v, dict))
        items.append(f"<li><code>{html.escape(str(path))}</code>: {len(rows)} episodes, "
                     f"policies {html.escape(', '.join(map(str, rows['label'].unique())))}, "
                     f"plant {html.escape(plants)}, seeds {int(rows['seed'].min())}–"
                     f"{int(rows['seed'].max())}"
                     + (f"<br>policy artefacts: {what}" if what else "") + "</li>")
    return "<ul class=\"meta\">" + "".join(items) + "</ul>"


def _artefact(spec: Any) -> str:
    """A policy's file: a run folder's spec stands for its final ``model.pt``."""
    spec = str(spec)
    if spec in {"rule", "geometric", "random"} or PurePath(spec).suffix in {
            ".pt", ".fmu", ".yaml", ".yml"}:
        return spec
    return str(PurePath(spec) / "model.pt")


def _count(n: int, one: str, many: str = "") -> str:
    return f"{n} {one if n == 1 else (many or one + 's')}"


def build_html(data: ReportData, images: Sequence[tuple[str, str, str, bytes]]) -> str:
    """The report page; ``images``: (stem, heading, caption, PNG bytes)."""
    modes = data.results["acceptance"].unique() if "acceptance" in data.results else []
    sections = [
        "<h2>Policies</h2>",
        html_table(compare(data.results, ["label"]), [("label", "policy")]),
        "<h2>Per scenario</h2>",
        html_table(compare(data.results, ["scenario", "label"]),
                   [("scenario", "scenario"), ("label", "policy")]),
    ]
    for stem, heading, caption, png in images:
        encoded = base64.b64encode(png).decode("ascii")
        sections.append(f'<h2 id="{stem}">{html.escape(heading)}</h2><figure>'
                        f'<img src="data:image/png;base64,{encoded}" alt="{html.escape(heading)}">'
                        f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>BoltTwin evaluation report</title>"
            f"<style>{CSS}</style></head><body>"
            "<h1>BoltTwin evaluation report</h1>"
            f"<p class=\"meta\">{_count(len(data.results), 'episode')}, "
            f"{_count(len(data.policies), 'policy', 'policies')}"
            + (f" under {_count(len(modes), 'acceptance rule')}" if len(modes) > 1 else "")
            + ", "
            f"{_count(len(data.scenarios), 'scenario')}, from:</p>{_sources_html(data)}"
            + "\n".join(sections)
            + f"<script>{LOAD_SCRIPT}</script></body></html>\n")


def write_report(dirs: Sequence[Path], out: Path | None = None) -> Path:
    """Write the HTML report (default ``dirs[0]/report/report.html``) and its PNGs beside
    it (the HTML embeds them; the files are for slides); returns the HTML's path. Nothing
    is written outside the report's folder."""
    out = Path(out) if out is not None else Path(dirs[0]) / "report" / "report.html"
    if out.is_dir():
        raise ReportError(f"--out {out}: is a folder; expected an HTML file path")
    data = load_report_data(dirs)
    png_dir = out.parent
    png_dir.mkdir(parents=True, exist_ok=True)
    images = []
    for stem, heading, caption, plot in PLOTS:
        png = render_png(plot(data))
        write_bytes(png_dir / f"{stem}.png", png)
        images.append((stem, heading, caption, png))
    write_text(out, build_html(data, images))
    return out


# --------------------------------------------------------------------------- CLI
def add_report_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``report`` on a ``bolttwin`` subparsers object."""
    p = subparsers.add_parser("report", help="HTML report of evaluation folders",
                              description=__doc__.split("\n")[0])
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                   help="folders written by bolttwin evaluate")
    p.add_argument("--out", type=Path, default=None,
                   help="HTML file (default: DIR/report/report.html of the first DIR); "
                   "the plots are written beside it")
    p.set_defaults(func=cmd_report)
    return p


def cmd_report(args: argparse.Namespace) -> int:
    """``bolttwin report``: exit 0, or 2 on a folder without usable results."""
    try:
        out = write_report(args.dirs, args.out)
    except ReportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out} (plots also in {out.parent}/)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bolttwin")
    add_report_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["report", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    from agent.report import main as _main

    sys.exit(_main())
