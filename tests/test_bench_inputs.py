"""Bad options of the benches that take scenario fields and files: one error line, exit 2."""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO_DIR = Path(__file__).resolve().parent.parent


def _bench(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", REPO_DIR / "bench" /
                                                  f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


STATION_ARGS = ["--field", "episode.plan_within_travel", "--values", "true", "--episodes", "1",
                "--plant", "inprocess"]


@pytest.mark.parametrize(("extra", "message"), [
    (["--set", "foo"], "--set foo: expected SECTION.NAME=VALUE of a field other than --field"),
    (["--set", "episode.plan_within_travel=false"], "a field other than --field"),
    (["--set", "station.weight_moment=every_pose", "--set", "station.weight_moment=as_placed"],
     "station.weight_moment is set twice"),
])
def test_station_set_option_errors(extra: list[str], message: str, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _bench("station").parse_args([*STATION_ARGS, *extra, "--out",
                                      str(tmp_path / "s.json")])
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_station_set_value_the_scenario_refuses(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    station = _bench("station")
    station.BUILD = tmp_path / "copies"  # keep the copies out of build/
    code = station.main([*STATION_ARGS, "--set", "station.weight_moment=bogus", "--out",
                         str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert code == 2 and "station.weight_moment = 'bogus'" in err and "Traceback" not in err
    assert not list((tmp_path / "copies").glob("*.yaml"))  # no copy left behind
    assert not (tmp_path / "s.json").exists()


def test_station_on_the_in_process_plant_refuses_a_scenario_that_binds_fmus(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    station = _bench("station")
    station.BUILD = tmp_path / "copies"
    vendor = REPO_DIR / "scenarios" / "vendor" / "m12_vendor_servo.yaml"
    code = station.main([*STATION_ARGS, "--scenario", str(vendor), "--out",
                         str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "vendor_servo.yaml': the in-process plant runs" in err  # the copy's absolute path
    assert not list((tmp_path / "copies").glob("*.yaml"))


@pytest.mark.parametrize(("args", "message"), [
    (["--episodes", "0"], "--episodes 0: expected at least 1"),
    (["--scenario", "no_such.yaml"], "no_such.yaml: scenario file not found"),
])
def test_jam_soak_errors(args: list[str], message: str, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(REPO_DIR / "bench" / "jam_soak.py"), *args,
                           "--out", str(tmp_path / "soak.json")],
                          capture_output=True, text=True, timeout=120, cwd=REPO_DIR)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "soak.json").exists()


@pytest.mark.parametrize(("bench", "args", "message"), [
    ("worker_start", ["--workers", "0"], "--workers 0: expected at least 1"),
    ("worker_start", ["--out", "/proc/x.json"], "cannot be written"),
    ("worker_start", ["--out", "{file}/x.json"], "cannot make its folder"),
    ("worker_start", ["--out", "{tmp}"], "expected a file path in a writable folder"),
    ("test_step", ["--rounds", "0"], "--rounds 0: expected at least 1"),
    ("test_step", ["--variant", "a=b"], "expected NAME=CHECKOUT::PYTEST_ARGS"),
    ("test_step", ["--variant", "a={tmp}::-q"], "has no tests/ folder"),
    ("test_step", ["--out", "{tmp}"], "expected a file path in a writable folder"),
])
def test_speed_bench_errors(bench: str, args: list[str], message: str, tmp_path: Path) -> None:
    """Bad options and an --out that cannot be written stop before any work: one line,
    exit 2."""
    (tmp_path / "file").write_text("")
    args = [a.format(file=tmp_path / "file", tmp=tmp_path) for a in args]
    proc = subprocess.run([sys.executable, str(REPO_DIR / "bench" / f"{bench}.py"), *args],
                          capture_output=True, text=True, timeout=120, cwd=REPO_DIR)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(("weight_moment", "planned", "tag"), [
    ("every_pose", False, "every_pose"), (None, True, "planned"),
    ("every_pose", True, "every_pose-planned")])
def test_library_switches_copy_every_scenario_with_the_fields_set(
        weight_moment: str | None, planned: bool, tag: str, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import yaml

    monkeypatch.syspath_prepend(str(REPO_DIR / "bench"))  # as when run as a script
    library = _bench("library")
    library.BUILD = tmp_path
    monkeypatch.setenv("BOLTTWIN_ALLOW_OUTSIDE_TABLES", "0")  # copies_of sets it; undone after
    fields = library.switched_fields(weight_moment, planned)
    assert library.switches_tag(weight_moment, planned) == tag
    shipped, heldout, suffix = library.copies_of(fields, tag)
    assert len(shipped) == len(library.LIBRARY) and len(heldout) == len(library.HELDOUT)
    for original, copy in zip([*library.LIBRARY, *library.HELDOUT], [*shipped, *heldout],
                              strict=True):
        source = yaml.safe_load(Path(original).read_text(encoding="utf-8"))
        data = yaml.safe_load(Path(copy).read_text(encoding="utf-8"))
        assert Path(copy).parent == tmp_path / f"library-{tag}"
        # the JSON names a copy by its original's name: the suffix is what the copy added
        assert data["name"] == source.get("name", Path(original).stem) + suffix
        assert data.get("station", {}).get("weight_moment") == (
            weight_moment or source.get("station", {}).get("weight_moment"))
        assert data.get("episode", {}).get("plan_within_travel") == (
            True if planned else source.get("episode", {}).get("plan_within_travel"))


@pytest.mark.parametrize(("args", "message"), [
    (["--steps", "0"], "--steps: 0: expected an integer >= 1"),
    (["--envs", "x"], "--envs: 'x': expected an integer >= 1"),
    (["--episodes", "-1"], "--episodes: -1: expected an integer >= 1"),
    (["--seed", "-1"], "--seed: -1: expected an integer >= 0"),
    (["--eval-every", "0"], "--eval-every: 0: expected an integer >= 1"),
])
def test_library_refuses_bad_numbers_before_training(args: list[str], message: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _bench("library").main(args)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err and "Traceback" not in err


def test_library_refuses_an_out_it_cannot_write_before_training(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    read_only = tmp_path / "read-only"
    read_only.mkdir()
    (read_only / "library.json").write_text("{}")
    read_only.chmod(0o555)  # the file is writable, but its folder cannot take the new one
    outs = [tmp_path, Path("/proc/bolttwin-library.json"), Path("/dev/null")]
    if os.geteuid() != 0:  # root writes into a read-only folder
        outs.append(read_only / "library.json")
    for out in outs:  # a folder; not writable; a device
        with pytest.raises(SystemExit) as exit_info:
            _bench("library").main(["--out", str(out)])
        assert exit_info.value.code == 2
        assert f"--out {out}: expected a writable JSON file path" in capsys.readouterr().err


def test_library_run_folders_differ_with_the_settings() -> None:
    library = _bench("library")
    names = set()
    for change in ({}, {"steps": 2047}, {"plant": "inprocess"}, {"envs": 2},
                   {"eval_every": 1024}, {"tag": "-planned"}):
        settings = {"steps": 2048, "seed": 0, "plant": "fmu", "envs": 8, "eval_every": 50_000,
                    "eval_episodes": 60, "tag": "", **change}
        names.add(library.run_name(argparse.Namespace(**settings)))
    assert len(names) == 6 and "mappo-s0-2047" in names
    default = argparse.Namespace(steps=100_000, seed=1, plant="fmu", envs=8, eval_every=50_000,
                                 eval_episodes=60, tag="-every_pose")
    assert library.run_name(default) == "mappo-s1-100k-every_pose"  # the documented folders


def test_library_turns_a_run_or_evaluation_folder_clash_into_one_error_line(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    library = _bench("library")
    monkeypatch.setattr(library, "train_library", lambda args: {"run_dir": "runs/x"})

    def clash(*args: object) -> None:
        raise ValueError("runs/x/evaluation.json: policy x is not the one whose episodes "
                         "are there")

    monkeypatch.setattr(library, "evaluate_on", clash)
    code = library.main(["--steps", "1024", "--out", str(tmp_path / "l.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: runs/x/evaluation.json: policy x")
    assert "remove the folder named above" in err and not (tmp_path / "l.json").exists()
