"""Evaluation report: Wilson intervals, the policy comparison, a self-contained HTML file
with its PNGs, several result folders, user errors, and the page rendered by Chromium.

The browser test needs Debian's Chromium on PATH (``apt-get install -y chromium``) and is
skipped without it."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from agent.evaluate import EvalConfig, InlineBackend, evaluate
from agent.report import (
    PLOTS,
    _travel_cell,
    build_html,
    compare,
    load_report_data,
    main,
    plot_envelope,
    wilson_interval,
    write_report,
)

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = [str(REPO / "scenarios" / "default.yaml"),
             str(REPO / "scenarios" / "m12_measured_poses.yaml")]
CHROMIUM_INSTALL = "apt-get update && apt-get install -y chromium"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two evaluation folders: rule + random, and rule again (another seed)."""
    base = tmp_path_factory.mktemp("report")
    first, second = base / "both", base / "rule_again"
    evaluate(EvalConfig(["rule", "random"], SCENARIOS, 2, first, plant="inprocess"),
             InlineBackend(), progress=False)
    evaluate(EvalConfig(["rule"], SCENARIOS[:1], 2, second, plant="inprocess", seed=100),
             InlineBackend(), progress=False)
    return first, second


@pytest.fixture(scope="module")
def report(folders: tuple[Path, Path]) -> Path:
    return write_report([folders[0]])


def test_wilson_interval_known_values() -> None:
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    lo, hi = wilson_interval(0, 0)
    assert lo != lo and hi != hi  # NaN: no episodes, no interval


def test_comparison_counts_each_policy(folders: tuple[Path, Path]) -> None:
    results = pd.read_parquet(folders[0] / "results.parquet")
    data = load_report_data([folders[0]])
    table = compare(data.results, ["label"]).set_index("label")
    for policy, rows in results.groupby("policy"):
        row = table.loc[policy]
        assert row["episodes"] == len(rows) == 4
        assert row["success_rate"] == pytest.approx(rows["success"].mean())
        assert row["jam_rate"] == pytest.approx(rows["jam"].mean())
        assert row["travel_limited_rate"] == pytest.approx(
            (rows["travel_limited_moves"] > 0).mean())
        assert row["max_shaft_set_mm"] == pytest.approx(rows["peak_shaft_set_mm"].max())
        assert row["p95_shaft_set_mm"] == pytest.approx(rows["peak_shaft_set_mm"].quantile(0.95))
        assert row["travel_min_mm"] == row["travel_max_mm"] == 3.0
        assert row["mean_steps"] == pytest.approx(rows["steps"].mean())
        assert row["mean_final_offset_mm"] == pytest.approx(rows["final_offset_radial_mm"].mean())
        assert row["ci_low"] <= row["success_rate"] <= row["ci_high"]
    # Results written before the column existed: the share is unknown, not zero.
    old = compare(data.results.drop(columns=["travel_limited_moves", "peak_shaft_set_mm",
                                             "shaft_travel_max_mm"]), ["label"])
    assert old["travel_limited_rate"].isna().all() and old["max_shaft_set_mm"].isna().all()
    assert old["travel_max_mm"].isna().all()


def test_the_travel_cell_says_what_was_used_of_which_limit() -> None:
    def cell(used: list[float], limits: list[float]) -> str:
        rows = pd.DataFrame({"peak_shaft_set_mm": used, "shaft_travel_max_mm": limits,
                             "success": True, "steps": 1, "final_tilt_max_deg": 0.0,
                             "final_offset_radial_mm": 0.0, "jam": False,
                             "peak_wall_force_n": 0.0, "label": "p"})
        return _travel_cell(compare(rows, ["label"]).iloc[0])

    assert cell([1.0, 2.0, 3.0], [3.0] * 3) == "2.90 / 3.00 of 3.00"
    # two scenarios pooled; 1 + 0.95 x 1.5 = 2.425, which is 2.4249... in binary
    assert cell([1.0, 2.5], [2.5, 3.0]) == "2.42 / 2.50 of 2.50–3.00"
    old = compare(pd.DataFrame({"success": [True], "steps": [1], "final_tilt_max_deg": [0.0],
                                "final_offset_radial_mm": [0.0], "jam": [False],
                                "peak_wall_force_n": [0.0], "label": ["p"]}), ["label"])
    assert _travel_cell(old.iloc[0]) == "–"


def test_report_is_one_self_contained_html_with_its_pngs(folders: tuple[Path, Path],
                                                         report: Path) -> None:
    assert report == folders[0] / "report" / "report.html"
    page = report.read_text(encoding="utf-8")
    sources = re.findall(r'<img[^>]*\ssrc="([^"]*)"', page)
    assert len(sources) == len(PLOTS) >= 5
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    for src in sources:
        assert base64.b64decode(src.split(",", 1)[1]).startswith(PNG_MAGIC)
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing loaded from elsewhere
    assert "http://" not in page and "https://" not in page
    assert "document.body.dataset.loaded" in page
    for stem, heading, _, _ in PLOTS:
        assert (folders[0] / "report" / f"{stem}.png").read_bytes().startswith(PNG_MAGIC)
        assert heading in page
    assert "<td class=\"text\">rule</td>" in page and "<td class=\"text\">random</td>" in page


def test_several_folders_compare_policies(folders: tuple[Path, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "compare.html"
    own = folders[0] / "report"
    before = {p.name: p.read_bytes() for p in own.glob("*")} if own.is_dir() else {}
    assert main([str(folders[0]), str(folders[1]), "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    page = out.read_text(encoding="utf-8")
    # "rule" is in both folders, so each is labelled with its folder's name.
    for label in ("rule [both]", "rule [rule_again]", "random"):
        assert f'<td class="text">{label}</td>' in page
    data = load_report_data(list(folders))
    assert data.labels == ["rule [both]", "random", "rule [rule_again]"]
    assert len(data.results) == 8 + 2
    # the comparison's plots go beside it; the first folder's own report is left alone
    assert (tmp_path / f"{PLOTS[0][0]}.png").read_bytes().startswith(PNG_MAGIC)
    after = {p.name: p.read_bytes() for p in own.glob("*")} if own.is_dir() else {}
    assert after == before


def test_the_header_counts_policies_not_policy_and_rule_pairs(folders: tuple[Path, Path],
                                                              tmp_path: Path) -> None:
    """Under both acceptance rules each policy has two labels (rows), but it is one policy."""
    results = pd.read_parquet(folders[0] / "results.parquet")
    measured = results.assign(acceptance="measured",
                              episode_id=results["episode_id"] + "-measured")
    both = tmp_path / "both_rules"
    both.mkdir()
    pd.concat([results, measured], ignore_index=True).to_parquet(both / "results.parquet")
    data = load_report_data([both])
    assert len(data.labels) == 4 and data.policies == ["rule", "random"]
    page = build_html(data, [])
    assert "8 episodes" not in page and "16 episodes, 2 policies under 2 acceptance rules, " \
        "2 scenarios, from:" in page
    single = build_html(load_report_data([folders[0]]), [])
    assert "8 episodes, 2 policies, 2 scenarios, from:" in single


def test_folders_of_the_same_name_stay_apart(folders: tuple[Path, Path], tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """runs/a/eval and runs/b/eval: each policy keeps its own rows, labelled by as much of
    the path as tells them apart; the same folder twice is an error (it would count its
    episodes twice)."""
    a, b = tmp_path / "a" / "eval", tmp_path / "b" / "eval"
    shutil.copytree(folders[0], a)
    shutil.copytree(folders[1], b)
    data = load_report_data([a, b])
    assert data.labels == ["rule [a/eval]", "random", "rule [b/eval]"]
    counts = compare(data.results, ["label"]).set_index("label")["episodes"]
    assert counts.to_dict() == {"rule [a/eval]": 4, "random": 4, "rule [b/eval]": 2}
    # only the folders whose names clash grow
    c, d, other = tmp_path / "c" / "eval", tmp_path / "x" / "d" / "eval", tmp_path / "other"
    for folder in (c, d, other):
        shutil.copytree(folders[1], folder)
    tags = load_report_data([c, d, other]).labels
    assert tags == ["rule [c/eval]", "rule [d/eval]", "rule [other]"], tags
    assert main([str(a), str(a / ".." / "eval")]) == 2
    assert f"{a / '..' / 'eval'}: given twice; expected each result folder once" in \
        capsys.readouterr().err


def test_scenarios_of_one_name_but_other_contents_stay_apart(folders: tuple[Path, Path],
                                                             tmp_path: Path) -> None:
    """Two folders' ``default`` scenarios: the same file merges; a file of that name with
    other contents (another tolerance, say) is another scenario, with its own rows (they
    merged into one, drawn with the first one's tolerance)."""
    import json

    assert load_report_data(list(folders)).scenarios == ["default", "m12-measured-poses"]
    edited = tmp_path / "edited"
    shutil.copytree(folders[1], edited)
    manifest = json.loads((edited / "evaluation.json").read_text())
    for entry in manifest["scenarios"].values():
        entry["sha256"] = "0" * 64  # the file changed between the two evaluations
    (edited / "evaluation.json").write_text(json.dumps(manifest))
    data = load_report_data([folders[0], edited])
    assert data.scenarios == ["default [both]", "m12-measured-poses", "default [edited]"]
    counts = compare(data.results, ["scenario", "label"]).set_index(["scenario", "label"])
    assert counts["episodes"].to_dict() == {
        ("default [both]", "rule [both]"): 2, ("default [both]", "random"): 2,
        ("m12-measured-poses", "rule [both]"): 2, ("m12-measured-poses", "random"): 2,
        ("default [edited]", "rule [edited]"): 2}
    assert set(data.trajectories["scenario"]) == set(data.scenarios)
    # the envelope: a policy's empty panel (not played there) no longer sets its column's
    # limits to 0-1, which hid the episodes beyond them
    axes = np.array(plot_envelope(data).axes).reshape(len(data.labels), len(data.scenarios))
    for j, name in enumerate(data.scenarios):
        rows = data.results[data.results["scenario"] == name]
        for ax in axes[:, j]:
            assert ax.get_xlim()[1] >= rows["init_tilt_max_deg"].max() > 0
            assert ax.get_ylim()[1] >= rows["init_offset_radial_mm"].max() > 0


def test_a_report_out_that_is_a_folder_is_one_error(folders: tuple[Path, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(folders[0]), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"--out {tmp_path}: is a folder; expected an HTML file path" in err
    assert not list(tmp_path.iterdir())


def test_a_folder_without_results_is_one_error(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "results.parquet: not found" in err
    assert "Traceback" not in err


def test_html_renders_every_plot_in_chromium(report: Path, tmp_path: Path) -> None:
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip(f"chromium is not on PATH; install it with: {CHROMIUM_INSTALL}")
    dom = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000",
         f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", report.as_uri()],
        capture_output=True, text=True, timeout=120, check=True).stdout
    body = re.search(r"<body[^>]*>", dom)
    assert body is not None, dom[:500]
    loaded = re.search(r'data-loaded="(\d+)"', body.group(0))
    assert loaded is not None, f"the load script did not run: {body.group(0)}"
    images = len(re.findall(r"<img\b", dom))
    assert images >= 5
    assert int(loaded.group(1)) == images
