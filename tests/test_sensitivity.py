"""The sensitivity study: its configuration, its runner (one sweep per reading) and its aggregate."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from gradband.attack.criteria import ValidationConfig
from gradband.cli.main import main
from gradband.errors import ConfigError
from gradband.experiments.sensitivity import load_study_config, run_study
from gradband.report.columns import SENSITIVITY_COLUMNS
from gradband.report.sensitivity import CSV_FILE, FIGURE_FILE

CapSys = pytest.CaptureFixture[str]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: Two readings on two 8 x 8 maps, one preset, small budgets: a few seconds in all.
TINY_STUDY = """
reference = "base"

[base]
sizes = [8]
maps_per_size = 2
maps_per_job = 2
presets = ["blind"]
defences = ["gb"]
baselines = ["random"]

[base.train]
max_updates = 1500
max_seconds = 20.0

[base.defence]
max_updates = 60
max_seconds = 5.0

[base.execution]
workers = 1
max_retries = 0

[[readings]]
name = "base"
factor = "defaults"
overrides = {}

[[readings]]
name = "degree-1"
factor = "degree"
overrides = { cdg = { degree = 1 }, "validation.epsilon_factor" = 2.0 }
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_readings_are_the_base_with_their_overrides(tmp_path: Path) -> None:
    study = load_study_config(_write(tmp_path, TINY_STUDY))
    assert [r.name for r in study.readings] == ["base", "degree-1"]
    base, deg = study.readings
    assert base.config == study.base and base.overrides == ()
    assert deg.config.cdg.degree == 1 and deg.config.validation.epsilon_factor == 2.0
    assert dict(deg.overrides) == {"cdg.degree": 1, "validation.epsilon_factor": 2.0}
    # everything else is the base's
    assert deg.config.train == study.base.train and deg.config.sizes == (8,)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int, str]:
    """The tiny study, run once through the command line."""
    tmp = tmp_path_factory.mktemp("sensitivity")
    config = _write(tmp, TINY_STUDY)
    out = tmp / "runs"
    code = main(["sensitivity", "--config", str(config), "--out", str(out), "--quiet"])
    return config, out, code, (out / "report" / "report.md").read_text(encoding="utf-8")


def test_tiny_study_writes_every_reading_and_the_aggregate(tiny_run: tuple[Path, Path, int, str]) -> None:
    _, out, code, report = tiny_run
    assert code == 0
    for name in ("base", "degree-1"):
        assert (out / name / "results.sqlite").is_file()
    assert (out / "report" / FIGURE_FILE).read_bytes().startswith(PNG_MAGIC)
    with (out / "report" / CSV_FILE).open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["reading"], r["factor"], r["size"], r["preset"]) for r in rows] == [
        ("base", "defaults", "8", "blind"),
        ("degree-1", "degree", "8", "blind"),
    ]
    assert [r["reference"] for r in rows] == ["true", "false"]  # a boolean (docs/data-dictionary.md)
    assert list(rows[0]) == [c.name for c in SENSITIVITY_COLUMNS]
    for r in rows:
        assert r["maps"] == "2"  # an integer column: never 2.0
        cdg, lo, hi = float(r["cdg_precision"]), float(r["cdg_ci_low"]), float(r["cdg_ci_high"])
        assert 0.0 <= cdg <= 1.0
        assert lo != lo or lo <= cdg <= hi  # NaN with fewer than two maps of precision
        rnd = float(r["random_precision"])
        if rnd > 0:
            assert float(r["lift"]) == pytest.approx(cdg / rnd)
        assert 0.0 <= float(r["descent_stuck"]) <= 1.0
        assert float(r["critic_error"]) >= 0.0
    assert "| degree | degree-1 |" in report and "**base**" in report
    assert "`cdg.degree = 1`" in report and "Readings run: 2 of 2" in report


def test_resume_skips_finished_readings(tiny_run: tuple[Path, Path, int, str], capsys: CapSys) -> None:
    config, out, _, _ = tiny_run
    before = (out / "base" / "results.sqlite").stat().st_mtime_ns
    assert main(["sensitivity", "--config", str(config), "--out", str(out), "--resume", "--quiet"]) == 0
    printed = capsys.readouterr()
    assert "report:" in printed.out and printed.err == ""  # --quiet: no line per reading
    argv = ["sensitivity", "--config", str(config), "--out", str(out), "--resume", "--report-only", "--json"]
    assert main(argv) == 0
    printed = capsys.readouterr()
    doc = json.loads(printed.out)  # one JSON object; the text on stderr
    assert doc["command"] == "sensitivity" and doc["report"] == str(out / "report" / "report.md")
    assert doc["failed"] == 0 and doc["readings"] == [] and "report:" in printed.err
    assert (out / "base" / "results.sqlite").stat().st_mtime_ns >= before
    # without --resume a finished reading's directory is refused, as a sweep's is
    assert main(["sensitivity", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    assert "run directory is not empty" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            TINY_STUDY.replace('"validation.epsilon_factor" = 2.0', '"cdg.nope" = 1'),
            "reading 'degree-1': unknown key 'cdg.nope'",
        ),
        (TINY_STUDY.replace("{ degree = 1 }", "{ degree = -1 }"), "reading 'degree-1'"),
        (TINY_STUDY.replace('name = "degree-1"', 'name = "BASE"'), "reading name 'BASE' given twice"),
        (TINY_STUDY.replace('name = "degree-1"', 'name = "../x"'), "readings[1]: key 'name'"),
        (TINY_STUDY.replace('reference = "base"', 'reference = "nope"'), "key 'reference'"),
        (TINY_STUDY.replace('factor = "degree"', "factor = 3"), "key 'factor'"),
        (TINY_STUDY.replace("maps_per_size = 2", "maps_per_size = 0"), "[base]"),
        (TINY_STUDY.split("[[readings]]")[0], "key 'readings'"),
        ("color = 1\n" + TINY_STUDY, "unknown key 'color'"),
    ],
)
def test_bad_study_is_one_line_and_exit_2(tmp_path: Path, capsys: CapSys, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    assert main(["sensitivity", "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gradband: error: ") and message in err
    assert not (tmp_path / "out").exists()


def test_only_names_readings(tmp_path: Path) -> None:
    study = load_study_config(_write(tmp_path, TINY_STUDY))
    with pytest.raises(ConfigError, match="no reading named 'nope'"):
        run_study(study, tmp_path / "out", only=["nope"])


def test_validation_greedy_is_a_setting_the_pipeline_honours(monkeypatch: pytest.MonkeyPatch) -> None:
    """ValidationConfig.greedy reaches every validate call of the pipeline, sampled ones seeded."""
    import gradband.experiments.pipeline as pipeline
    from gradband.experiments.sweep_config import SweepConfig, load_sweep_config

    assert ValidationConfig().greedy is True
    seen: list[tuple[Any, Any]] = []
    real = pipeline.validate

    def spy(*args: Any, **kw: Any) -> Any:
        seen.append((kw.get("greedy", True), kw.get("seed")))
        return real(*args, **kw)

    monkeypatch.setattr(pipeline, "validate", spy)
    maps = pipeline.job_maps(6, 0.1, 0, [0])
    base = load_sweep_config(None, {"train.max_updates": 1500, "train.max_seconds": 10.0}, base=SweepConfig())
    for greedy in (True, False):
        cfg = load_sweep_config(None, {"validation.greedy": greedy, "baselines": ["random"], "defences": []}, base=base)
        pipeline.run_pipeline("job-g", maps, ["m0"], "blind", 7, cfg)
    assert seen == [(True, None), (True, None), (False, 7), (False, 7)]


def test_readings_whose_ci_is_apart_from_the_reference_are_named() -> None:
    from gradband.report.sensitivity import _apart_line

    def row(name: str, est: float, lo: float, hi: float, ref: bool = False) -> dict[str, Any]:
        return {"reading": name, "cdg_precision": est, "cdg_ci_low": lo, "cdg_ci_high": hi, "reference": int(ref)}

    ref = row("defaults", 0.15, 0.1, 0.2, ref=True)
    line = _apart_line([ref, row("up", 0.35, 0.3, 0.4), row("near", 0.25, 0.19, 0.31), row("down", 0.05, 0.0, 0.09)])
    assert line.startswith("95 % CI apart from the reference's: up (+20.0 points), down (-10.0 points);")
    assert "near" not in line
    assert _apart_line([ref, row("near", 0.25, 0.19, 0.31)]) == "Every reading's 95 % CI overlaps the reference's."


def test_maps_without_precision_are_named_with_the_reason() -> None:
    from gradband.report.sensitivity import _unjudged_line

    def row(name: str, judged: int, trained: int) -> dict[str, Any]:
        return {"reading": name, "size": 20, "preset": "blind", "cdg_judged": judged, "well_trained": trained}

    assert _unjudged_line([row("defaults", 32, 32)]) == ""
    line = _unjudged_line([row("defaults", 32, 32), row("eps30", 0, 32), row("sparse", 30, 31)])
    assert "eps30 (20 x 20, blind: 0 of 32)" in line and "sparse (20 x 20, blind: 30 of 31)" in line
    assert "defaults" not in line and "F_attack > 0" in line


def test_a_stopped_reading_ends_the_study(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A sweep stopped by a signal (jobs left pending) stops the study instead of starting the next reading."""
    from gradband.experiments import sweep
    from gradband.experiments.sensitivity import load_study_config, run_study

    path = tmp_path / "study.toml"
    path.write_text(
        'reference = "a"\n[base]\nsizes = [6]\nmaps_per_size = 2\n'
        '[[readings]]\nname = "a"\nfactor = "defaults"\noverrides = {}\n'
        '[[readings]]\nname = "b"\nfactor = "f"\noverrides = { "env.connectivity" = 8 }\n'
    )
    ran: list[str] = []
    monkeypatch.setattr(sweep, "run_sweep", lambda config, target, **kw: ran.append(Path(target).name))
    monkeypatch.setattr(sweep, "sweep_summary", lambda target: sweep.SweepSummary(total=2, done=1, failed=0))
    lines: list[str] = []
    assert set(run_study(load_study_config(path), tmp_path / "out", log=lines.append)) == {"a"}
    assert ran == ["a"] and "stopped during reading a" in lines[-1]
    monkeypatch.setattr(sweep, "sweep_summary", lambda target: sweep.SweepSummary(total=2, done=2, failed=0))
    ran.clear()
    run_study(load_study_config(path), tmp_path / "out2")
    assert ran == ["a", "b"]
