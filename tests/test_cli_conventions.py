"""One rule for every command's flags (gradband.cli.options, module docstring), checked by walking
every subcommand's parser; each exception is listed here with its reason. Then what the flags do
where they were added last: ``certify --force``, ``report`` / ``export`` / ``sweep --json`` and
``--quiet``, ``sweep --seeds``, and the headline table and report command at the end of a sweep."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest

from cli_helpers import CapSys, assert_one_line_error, leaf_parsers, run
from gradband.cli.main import main
from gradband.cli.options import is_seed_option, seed_list_type, seed_type
from gradband.experiments.sweep_config import load_sweep_config
from gradband.report.markdown import headline_for

TESTS = Path(__file__).parent
FAKE = ("--job-fn", "fake_jobs:fake_job", "--workers", "1")

#: Commands that write an --out directory without --force: a run directory is continued with
#: --resume, never cleared by a flag (it may hold hours of results).
NO_FORCE = {
    "sweep": "a run directory: --resume continues it; a non-empty one without --resume is refused",
    "sensitivity": "a study's run directories: --resume continues them",
    "demo": "its run directory is resumed by design (the README's main job, run again)",
}
#: Commands without --quiet: nothing on stderr to silence (no progress bar, no chatter), only errors.
NO_QUIET = {
    "map generate": "writes one map file; prints one line on stdout and nothing on stderr",
    "map show": "prints the map itself on stdout and nothing on stderr",
    "map check": "prints one line per map file on stdout and nothing on stderr",
    "view": "prints its summary on stdout and nothing on stderr (no progress bar: seconds per thousand maps)",
}
#: Commands without --json: what they print is not a summary.
NO_JSON = {
    "map show": "prints a map (the .json map format is the machine-readable one)",
    "map generate": "its output is the map file (.json is a format of its own); it prints one line",
    "map check": "prints OK per file or one error line; the exit status is the answer",
}


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {flag: action for action in parser._actions for flag in action.option_strings}


COMMANDS = {" ".join(path): parser for path, parser in leaf_parsers().items()}


def test_the_walk_sees_every_command() -> None:
    expected = {"map generate", "map show", "map check", "train", "eval", "attack", "certify", "sweep", "export"}
    expected |= {"defend", "report", "demo", "sensitivity"}
    assert expected <= set(COMMANDS)
    for name in (*NO_FORCE, *NO_QUIET, *NO_JSON):  # an exception names a real command
        assert name in COMMANDS, name


def _writes_out_dir(parser: argparse.ArgumentParser) -> bool:
    out = _options(parser).get("--out")
    return out is not None and out.metavar in {"DIR", "RUN_DIR"}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_out_directory_has_force(name: str) -> None:
    parser = COMMANDS[name]
    options = _options(parser)
    if not _writes_out_dir(parser):
        assert name not in NO_FORCE
        return
    if name in NO_FORCE:
        assert "--force" not in options, f"{name} has --force now: drop it from NO_FORCE"
        assert name == "demo" or "--resume" in options  # a run directory is continued instead
        return
    force = options.get("--force")
    assert force is not None, f"gradband {name} writes --out DIR: add add_force_option / prepare_out_dir"
    assert force.dest == "force" and "clear a non-empty --out first" in (force.help or "")


def _required(name: str, flag: str, exceptions: dict[str, str], how: str) -> argparse.Action | None:
    """The action of ``flag`` of command ``name``, which must have it unless listed in
    ``exceptions`` (None then; and a listed command must not have it: the list stays true)."""
    options = _options(COMMANDS[name])
    if name in exceptions:
        assert flag not in options, f"{name} has {flag} now: drop it from the exceptions"
        return None
    action = options.get(flag)
    assert action is not None, f"gradband {name}: {how}"
    return action


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_quiet(name: str) -> None:
    quiet = _required(name, "--quiet", NO_QUIET, "add add_quiet_option")
    if quiet is not None:  # the one quiet flag (add_quiet_option): -q, and the hidden deprecated --no-progress
        alias = _options(COMMANDS[name])["--no-progress"]
        assert quiet.dest == "quiet" and "-q" in quiet.option_strings
        assert alias.dest == "quiet" and alias.help == argparse.SUPPRESS


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_summary_has_json(name: str) -> None:
    flag = _required(name, "--json", NO_JSON, "add add_json_option, human_output and emit_json")
    if flag is not None:
        assert flag.dest == "json" and "as one JSON object on stdout" in (flag.help or "")


def test_every_seed_option_takes_the_one_seed_rule() -> None:
    lists = []
    for name, parser in COMMANDS.items():
        for action in parser._actions:
            if not action.option_strings:
                continue
            if is_seed_option(action.dest):
                assert action.type is seed_type, (name, action.option_strings)
            elif action.dest == "seeds" or action.dest.endswith("_seeds"):
                assert action.type is seed_list_type, (name, action.option_strings)
                lists.append((name, action.option_strings[0]))
    assert lists == [("sweep", "--seeds")]


# ---------------------------------------------------------------------------------------------
# What the flags do
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, str]:
    """A finished sweep of two jobs (fake job function, --seeds 3,5): its run directory, stdout
    and stderr."""
    run_dir = tmp_path_factory.mktemp("conventions") / "run"
    argv = ["sweep", "--demo", "--sizes", "4", "--maps-per-size", "2", "--presets", "blind", "--seeds", "3,5"]
    with pytest.MonkeyPatch.context() as mp, _Capture() as cap:
        mp.syspath_prepend(str(TESTS))  # the spawned workers inherit sys.path
        code = main([*argv, "--out", str(run_dir), *FAKE, "--quiet"])
    assert code == 0, cap.err
    return run_dir, cap.out, cap.err


class _Capture:
    """stdout and stderr of a block (a module fixture cannot take capsys)."""

    def __enter__(self) -> _Capture:
        import contextlib
        import io

        self._out, self._err = io.StringIO(), io.StringIO()
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(contextlib.redirect_stdout(self._out))
        self._stack.enter_context(contextlib.redirect_stderr(self._err))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self.out, self.err = self._out.getvalue(), self._err.getvalue()


def finished_jobs(run_dir: Path) -> list[str]:
    import sqlite3

    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        return [r[0] for r in con.execute("SELECT job_id FROM jobs WHERE status = 'done'")]
    finally:
        con.close()


def test_sweep_ends_with_the_headline_and_the_report_command(swept: tuple[Path, str, str]) -> None:
    run_dir, out, err = swept
    lines = out.splitlines()
    assert (
        lines[0] == f"sweep {run_dir}: 2 of 2 job(s) done, 0 failed, 0 not run; results in {run_dir / 'results.sqlite'}"
    )
    table = "\n".join(line for line in lines if line.startswith("|"))
    assert table == headline_for(run_dir)  # gradband report's own headline table
    assert lines[-1] == f"next, the full report (figures, every table): gradband report {run_dir}"
    assert err == ""  # --quiet: no progress bars, no chatter
    # --seeds reached the configuration (saved with the run), one job per seed
    assert load_sweep_config(run_dir / "config.toml").seeds == (3, 5)
    assert sorted(j.split("-")[3] for j in finished_jobs(run_dir)) == ["s3", "s5"]


def test_sweep_json_is_one_object_with_the_headline(
    swept: tuple[Path, str, str], tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = Path(shutil.copytree(swept[0], tmp_path / "run"))
    monkeypatch.syspath_prepend(str(TESTS))
    code, out, err = run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE, "--json")
    assert code == 0, err
    doc = json.loads(out)  # exactly one JSON object: json.loads refuses anything after it
    assert out.count("\n") == 1
    assert doc["command"] == "sweep" and doc["out"] == str(run_dir)
    assert doc["jobs"] == {"total": 2, "done": 2, "failed": 0, "pending": 0}
    assert doc["report_command"] == f"gradband report {run_dir}"
    assert [(r["size"], r["preset"], r["density"]) for r in doc["headline"]] == [(4, "blind", 0.1)]
    row = doc["headline"][0]
    assert row["maps"] == 4 and 0 <= row["well_trained"] <= 4 and row["paper_precision"] is None  # no paper N = 4
    assert "| 4 | blind | 0.1 |" in err and "gradband report" in err  # the text went to stderr


@pytest.mark.parametrize("text", ["-1", "1,,2", "", "a", "1_0", str(2**63)])
def test_sweep_seeds_are_checked_at_parse_time(capsys: CapSys, tmp_path: Path, text: str) -> None:
    code, out, err = run(capsys, "sweep", "--quick", "--out", tmp_path / "run", "--seeds", text)
    assert_one_line_error(code, err, "argument --seeds", "see gradband sweep --help")
    assert out == "" and not (tmp_path / "run").exists()


def test_sweep_seeds_duplicates_are_the_configs_error(capsys: CapSys, tmp_path: Path) -> None:
    code, _, err = run(capsys, "sweep", "--quick", "--out", tmp_path / "run", "--seeds", "1,1")
    assert_one_line_error(code, err, "seeds")
    assert not (tmp_path / "run").exists()


def test_report_json_and_quiet(swept: tuple[Path, str, str], tmp_path: Path, capsys: CapSys) -> None:
    run_dir = Path(shutil.copytree(swept[0], tmp_path / "run"))
    code, out, err = run(capsys, "report", run_dir, "--json", "--quiet")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["command"] == "report" and doc["report"] == str(run_dir / "report.md")
    assert doc["jobs"] == {"done": 2, "failed": 0} and doc["sources"] == [str(run_dir)]
    assert [(r["size"], r["preset"]) for r in doc["headline"]] == [(4, "blind")]
    assert headline_for(run_dir) in err  # --json: the human text on stderr
    code, out, err = run(capsys, "report", run_dir, "--quiet")
    assert code == 0 and err == "" and headline_for(run_dir) in out
    code, _, err = run(capsys, "report", run_dir, "--force")
    assert_one_line_error(code, err, "--force applies to a merged report's --out DIR only")


def test_export_force_json_and_quiet(swept: tuple[Path, str, str], tmp_path: Path, capsys: CapSys) -> None:
    run_dir = swept[0]
    target = tmp_path / "tables"
    code, out, err = run(capsys, "export", run_dir, "--format", "csv.gz", "--out", target, "--json", "--quiet")
    assert code == 0, err
    doc = json.loads(out)
    names = sorted(Path(f).name for f in doc["files"])
    assert doc["command"] == "export" and doc["out"] == str(target) and doc["format"] == "csv.gz"
    assert names == sorted(p.name for p in target.iterdir()) and "jobs.csv.gz" in names
    assert "wrote" in err  # the text, on stderr with --json
    code, _, err = run(capsys, "export", run_dir, "--format", "csv.gz", "--out", target)
    assert_one_line_error(code, err, str(target), "not empty", "--force")
    code, out, err = run(capsys, "export", run_dir, "--format", "csv", "--out", target, "--force", "--quiet")
    assert code == 0 and err == ""
    assert sorted(p.name for p in target.iterdir()) == sorted(n.removesuffix(".gz") for n in names)  # replaced whole
    (target / "notes.txt").write_text("mine")
    code, _, err = run(capsys, "export", run_dir, "--out", target, "--force")
    assert_one_line_error(code, err, "notes.txt", "gradband export does not write")
    assert (target / "notes.txt").read_text() == "mine" and (target / "jobs.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tables"]  # nothing left beside it
