"""Tests of the report package's pieces without a sweep: the paper's numbers
(:mod:`gradband.report.paper`), the code revision a report and a run record, and the figures'
paper overlays. The end-to-end report is tested in ``test_report.py``."""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.figure import Figure

import gradband
import gradband.experiments.store as store_module
from gradband.agents.config import TrainConfig
from gradband.attack.criteria import f_attack_batch
from gradband.defence.config import DefenceConfig
from gradband.experiments.store import ResultStore, code_revision
from gradband.experiments.sweep_config import JobSpec, SweepConfig, to_toml
from gradband.report import paper
from gradband.report.figures import (
    budget_figure,
    plot_budget,
    plot_defences,
    plot_paper_times,
    plot_precision,
    plot_times,
)
from gradband.report.markdown import budget_section, clock_section, maps_run_section, revision_line, write_report
from gradband.report.queries import RunRevision, clock_table, connect, index_ranges, maps_run_table, run_revision
from store_rows import AGENT, DEFENCE, MAP


def test_the_paper_tables_cover_the_same_sizes_as_fractions() -> None:
    assert paper.SIZES == tuple(range(10, 101, 10))
    for table in (paper.GENERATION_PRECISION, paper.IMMUNE_PRECISION, *paper.TRAINING_SECONDS.values()):
        assert tuple(sorted(table)) == paper.SIZES
    for value in [*paper.GENERATION_PRECISION.values(), *paper.IMMUNE_PRECISION.values()]:
        assert 0 < value < 1
    # the extremes the paper's text quotes for Table "generation/immune precision"
    assert (min(paper.GENERATION_PRECISION.values()), max(paper.GENERATION_PRECISION.values())) == (0.9191, 0.9659)
    # (the text's lowest immune precision, 93.89 %, is the 100 x 100 row; the table's 70 x 70 row is lower)
    assert (min(paper.IMMUNE_PRECISION.values()), max(paper.IMMUNE_PRECISION.values())) == (0.9302, 0.9864)
    assert paper.IMMUNE_PRECISION[100] == 0.9389
    # the baseline comparison: GR lowest, traditional highest, gradient band in between
    assert paper.DEFENCE_IMMUNE_PRECISION == {"gb": 0.9550, "traditional": 0.9654, "gr": 0.8367}
    # gradient-band training is faster than traditional training at every size
    assert all(paper.TRAINING_SECONDS["gb"][n] < paper.TRAINING_SECONDS["traditional"][n] for n in paper.SIZES)
    assert paper.paper_precision(10) == (0.9444, 0.9864)
    assert paper.paper_seconds(100) == (32259.42, 1455.75)
    assert all(np.isnan(paper.paper_precision(6))) and all(np.isnan(paper.paper_seconds(0)))


def test_the_paper_defences_are_the_defence_methods() -> None:
    from gradband.defence.config import METHODS, PAPER_METHODS

    assert paper.DEFENCES == PAPER_METHODS
    assert set(paper.DEFENCE_NAMES) == set(METHODS)


def test_f_attack_reproduces_the_attack_effect_rows() -> None:
    s = paper.ATTACK_EFFECT_SETTINGS
    rows = paper.ATTACK_EFFECT
    got = f_attack_batch(
        np.array([r.arrived for r in rows]),
        np.array(s.destination),
        np.array([r.total_time for r in rows]),
        s.epsilon,
        s.w1,
        s.w2,
    )
    np.testing.assert_allclose(got, [r.f_attack for r in rows], atol=1e-9)


def test_code_revision_of_this_checkout() -> None:
    here = Path(gradband.__file__).resolve().parent
    try:
        tracked = subprocess.run(
            ["git", "ls-files", "--error-unmatch", "--", "__init__.py"], cwd=here, capture_output=True, check=False
        )
    except OSError:
        pytest.skip("no git on this machine")
    if tracked.returncode != 0:
        assert code_revision() == f"gradband {gradband.__version__}"
        return
    described = subprocess.run(
        ["git", "describe", "--always", "--dirty"], cwd=here, capture_output=True, text=True, check=True
    )
    assert code_revision() == described.stdout.strip()


@pytest.mark.parametrize("failure", ["no git", "not a checkout"])
def test_code_revision_falls_back_to_the_package_version(monkeypatch: pytest.MonkeyPatch, failure: str) -> None:
    def fake_run(args: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        if failure == "no git":
            raise FileNotFoundError(args[0])
        return subprocess.CompletedProcess(args, 128, "", "fatal: not a git repository")

    monkeypatch.setattr(store_module.subprocess, "run", fake_run)
    assert code_revision() == f"gradband {gradband.__version__}"


def test_revision_line() -> None:
    assert revision_line("abc1234", RunRevision("abc1234", "0.1.0", None)) == (
        "Code: this report was written by `abc1234`; the run was made by `abc1234`."
    )
    assert revision_line("def5678-dirty", RunRevision("abc1234", "0.1.0", "def5678")) == (
        "Code: this report was written by `def5678-dirty`; the run was made by `abc1234` and last resumed by `def5678`."
    )
    assert revision_line("abc1234", RunRevision("abc1234", "0.1.0", "abc1234")).endswith("made by `abc1234`.")
    assert revision_line("abc1234", RunRevision(None, "0.1.0", None)) == (
        "Code: this report was written by `abc1234`; the run's database records no revision "
        "(its gradband version: 0.1.0)."
    )
    assert revision_line("abc1234", RunRevision(None, None, None)).endswith("records no revision.")


def _store_without_revision(run_dir: Path) -> None:
    """A store as written before runs recorded their revision: ``version`` only."""
    spec = JobSpec("n8-blind-d0.1-s0-c000", 8, "blind", 0.1, 0, 0, (0,))
    with ResultStore(run_dir / "results.sqlite") as store:
        store.set_run_info({"version": "0.0.9"})
        store.write_job(
            spec,
            1.0,
            {
                "maps": [{**MAP, "map_uid": "m"}],
                "agents": [{**AGENT, "map_uid": "m", "well_trained": 1, "path_ratio": 1.0, "train_seconds": 1.0}],
                "defences": [{**DEFENCE, "map_uid": "m", "method": "gb", "immune_fair": 1.0}],
            },
        )


def test_a_store_without_a_revision_still_reports(tmp_path: Path) -> None:
    _store_without_revision(tmp_path)
    con = connect(tmp_path)
    try:
        assert run_revision(con) == RunRevision(None, "0.0.9", None)
    finally:
        con.close()
    text = write_report(tmp_path).read_text()
    assert f"Code: this report was written by `{code_revision()}`; the run's database records no revision" in text
    assert "(its gradband version: 0.0.9)." in text


def test_figures_draw_the_paper_numbers() -> None:
    fig = Figure()
    ax = plot_precision(fig.add_subplot(1, 3, 1), [], "blind", 0.1)
    (line,) = ax.get_lines()
    assert list(line.get_xdata()) == list(paper.SIZES)
    np.testing.assert_allclose(line.get_ydata(), [100 * paper.GENERATION_PRECISION[n] for n in paper.SIZES])
    rows = [
        {"method": m, "preset": "blind", "density": 0.1, "size": 10, "immune_fair": 0.5, "seconds_per_map": 1.0}
        for m in paper.DEFENCES
    ]
    ax = plot_defences(fig.add_subplot(1, 3, 2), rows, "blind", 0.1)
    levels = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines() if len(set(ln.get_ydata())) == 1)
    np.testing.assert_allclose(levels[-3:], sorted(100 * v for v in paper.DEFENCE_IMMUNE_PRECISION.values()))
    ax = plot_times(fig.add_subplot(1, 3, 3), rows, "blind", 0.1)
    assert not [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("paper: ")]  # not on our axis
    ax = plot_paper_times(Figure().add_subplot())
    paper_lines = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("paper: ")]
    assert sorted(list(ln.get_ydata()) for ln in paper_lines) == sorted(
        [[paper.TRAINING_SECONDS[m][n] for n in paper.SIZES] for m in ("gb", "traditional")]
    )


def _budget_row(source: str, k: int, rate: float, size: int | str = "all") -> dict[str, Any]:
    return {
        "size": size,
        "preset": "blind",
        "density": 0.1,
        "source": source,
        "n_cells": k,
        "valid": 10,
        "success": int(10 * rate),
        "success_rate": rate,
        "ci_low": max(rate - 0.2, 0.0),
        "ci_high": min(rate + 0.2, 1.0),
    }


def test_budget_curves_render_one_curve_per_attack() -> None:
    rows = [
        _budget_row("cdg", 2, 0.1),
        _budget_row("cdg", 1, 0.3),
        _budget_row("cdg-path", 1, 0.8),
        _budget_row("cdg-path", 3, 0.6),
        {**_budget_row("random", 1, 0.2), "valid": 3},  # few examples: hollow, n written
        _budget_row("cdg", 1, 0.9, size=10),  # another size: not in the pooled curves
        {**_budget_row("cdg", 5, 0.5), "preset": "perceptive"},
    ]
    ax = plot_budget(Figure().add_subplot(1, 1, 1), rows, "blind", 0.1)
    curves = {
        str(c.get_label()): (list(c.lines[0].get_xdata()), [round(float(y), 6) for y in c.lines[0].get_ydata()])
        for c in ax.containers
    }
    assert str(curves) == str(
        {
            "CDG": ([1, 2], [30.0, 10.0]),
            "CDG-path (ours)": ([1, 2, 3], [80.0, float("nan"), 60.0]),  # no line across k = 2: no examples there
            "random baffles": ([1], [20.0]),
        }
    )
    # the one point that rests on fewer than ten valid examples: hollow, its n written above it
    assert [t.get_text() for t in ax.texts] == ["n=3"]
    assert "ours" in ax.get_title() and ax.get_xlabel() == "cells added k"
    fig = budget_figure(rows, "blind", 0.1)
    from io import BytesIO

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    buf = BytesIO()
    FigureCanvasAgg(fig).print_png(buf)
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"


def test_budget_section_lists_pooled_rows_only_for_several_sizes() -> None:
    one = [_budget_row("cdg", 1, 0.3, size=20), _budget_row("cdg", 1, 0.3), _budget_row("cdg-path", 2, 0.5, size=20)]
    one.append(_budget_row("cdg-path", 2, 0.5))
    lines = budget_section(one)
    assert "## Attack budget curves (ours, beyond the paper)" in lines
    assert "| N | preset | density | k cells | CDG | CDG-path (ours) |" in lines
    body = [ln for ln in lines if ln.startswith("| 20 |") or ln.startswith("| all |")]
    assert body == [
        "| 20 | blind | 0.1 | 1 | 30.0 [10.0, 50.0] (10) | - |",
        "| 20 | blind | 0.1 | 2 | - | 50.0 [30.0, 70.0] (10) |",
    ]
    two = [*one, _budget_row("cdg", 1, 0.3, size=10)]
    assert sum(ln.startswith("| all |") for ln in budget_section(two)) == 2
    assert budget_section([]) == []


def _store_with_clock(run_dir: Path, config: SweepConfig | None) -> None:
    """A store of two 8 x 8 jobs with hand-set stage times against budgets of 10 s (train) and
    5 s (defence): job c000's training and traditional retraining reach their budgets."""
    with ResultStore(run_dir / "results.sqlite") as store:
        if config is not None:
            store.set_run_info({"config": to_toml(config)})
        for c, (train_s, gb_s, trad_s) in enumerate(((10.4, 1.0, 5.0), (6.0, 2.0, 4.9))):
            spec = JobSpec(f"n8-blind-d0.1-s0-c00{c}", 8, "blind", 0.1, 0, c, (c,))
            uids = [f"m{c}a", f"m{c}b"]
            store.write_job(
                spec,
                20.0,
                {
                    "maps": [{**MAP, "map_uid": u} for u in uids],
                    "agents": [
                        {**AGENT, "map_uid": u, "well_trained": int(not (c == 0 and i == 0))}
                        for i, u in enumerate(uids)
                    ],
                    "defences": [
                        # gb's agents keep to their training maps but lose the clean one (retention 0)
                        {
                            **DEFENCE,
                            "map_uid": u,
                            "method": m,
                            "well_trained": ok,
                            "retention": 0 if m == "gb" else ok,
                        }
                        for u in uids
                        for m, ok in (("gb", 1), ("traditional", 0 if c == 0 else None), ("gb-iterated", 1))
                    ],
                    "timings": [
                        {"stage": s, "seconds": t, "n_maps": 2}
                        for s, t in (
                            ("train", train_s),
                            ("defence_gb", gb_s),
                            ("defence_traditional", trad_s),
                            ("defence_gb-iterated", 99.0),
                        )
                    ],
                },
            )


_CLOCKED = SweepConfig(
    sizes=(8,),
    presets=("blind",),
    train=TrainConfig(max_seconds=10.0),
    defence=DefenceConfig(max_seconds=5.0),
)


def test_clock_table_counts_the_jobs_at_their_budget(tmp_path: Path) -> None:
    _store_with_clock(tmp_path, _CLOCKED)
    con = connect(tmp_path)
    try:
        rows = {r["stage"]: r for r in clock_table(con)}
    finally:
        con.close()
    assert list(rows) == ["train", "defence_gb", "defence_traditional"]  # no gr ran; iterated GB not listed
    train, gb, trad = rows["train"], rows["defence_gb"], rows["defence_traditional"]
    assert (train["budget_seconds"], train["jobs"], train["jobs_at_budget"]) == (10.0, 2, 1)
    assert (train["median_seconds"], train["max_seconds"]) == (pytest.approx(8.2), 10.4)
    assert (train["maps"], train["not_well_trained"]) == (4, 1)
    # not well trained counts the retraining's stop rule on its training maps, not retention
    assert (gb["budget_seconds"], gb["jobs_at_budget"], gb["maps"], gb["not_well_trained"]) == (5.0, 0, 4, 0)
    # 5.0 s is at a 5 s budget; maps the defence did not defend (well_trained NULL) are not counted
    assert (trad["jobs_at_budget"], trad["maps"], trad["not_well_trained"]) == (1, 2, 2)
    lines = clock_section(list(rows.values()))
    assert "## Wall-clock budgets (ours): where the clock ended a stage" in lines
    assert "| 8 | blind | 0.1 | train | 2 | 10 | 8 | 10 | 1 | 4 | 1 |" in lines
    assert any("train 10 s, defence 5 s" in ln for ln in lines)
    assert any("stop rule on its training maps" in ln for ln in lines)


def test_clock_section_says_when_no_job_reached_a_budget(tmp_path: Path) -> None:
    roomy = replace(_CLOCKED, train=TrainConfig(max_seconds=100.0), defence=DefenceConfig(max_seconds=50.0))
    _store_with_clock(tmp_path, roomy)
    con = connect(tmp_path)
    try:
        rows = clock_table(con)
    finally:
        con.close()
    assert rows and not any(r["jobs_at_budget"] for r in rows)
    lines = clock_section(rows)
    text = " ".join(lines)
    assert "No job reached its wall-clock budget per job (train 100 s, defence 50 s;" in text
    assert "| 8 | blind | 0.1 | train | 2 | 100 | 8 | 10 | 0 | 4 | 1 |" in lines  # the margin: 10.4 s of 100


@pytest.mark.parametrize("config", [None, replace(_CLOCKED, train=TrainConfig(), defence=DefenceConfig())])
def test_clock_table_is_empty_without_budgets(tmp_path: Path, config: SweepConfig | None) -> None:
    """No saved configuration, or infinite budgets (the defaults): no rows, no section."""
    _store_with_clock(tmp_path, config)
    con = connect(tmp_path)
    try:
        assert clock_table(con) == []
    finally:
        con.close()
    assert clock_section([]) == []
    assert "Wall-clock budgets" not in write_report(tmp_path).read_text()


def test_index_ranges_joins_consecutive_indices() -> None:
    assert index_ranges([7, 0, 1, 2, 5, 8, 2]) == "0-2, 5, 7-8"
    assert index_ranges([3]) == "3"
    assert index_ranges([]) == ""


def test_maps_run_table_says_which_maps_and_which_jobs_failed(tmp_path: Path) -> None:
    """Two pieces' worth of jobs with a gap (maps 0-1 and 4-5 done, 2-3 failed), a second seed,
    and a map-file job: the table gives the index ranges and the line of the failed job's error that names it."""
    with ResultStore(tmp_path / "results.sqlite") as store:
        for seed, chunk, indices in ((0, 0, (0, 1)), (0, 2, (4, 5)), (1, 0, (0, 1))):
            spec = JobSpec(f"n8-blind-d0.1-s{seed}-c00{chunk}", 8, "blind", 0.1, seed, chunk, indices)
            uids = [f"n8-d0.1-s{seed}-m{i:04d}" for i in indices]
            store.write_job(
                spec,
                1.0,
                {
                    "maps": [{**MAP, "map_uid": u} for u in uids],
                    "agents": [{**AGENT, "map_uid": u, "well_trained": 1} for u in uids],
                },
            )
        failed = JobSpec("n8-blind-d0.1-s0-c001", 8, "blind", 0.1, 0, 1, (2, 3))
        store.mark_failed(failed, 2.0, "MemoryError: out of memory\nTraceback (most recent call last): ...")
        perceptive = JobSpec("n8-perceptive-d0.1-s0-c000", 8, "perceptive", 0.1, 0, 0, (0, 1))
        store.mark_failed(perceptive, 2.0, "")
    con = connect(tmp_path)
    try:
        rows = maps_run_table(con)
    finally:
        con.close()
    blind, perc = rows
    assert (blind["jobs_done"], blind["jobs_failed"], blind["maps"]) == (3, 1, 6)
    assert blind["map_indices"] == "s0: 0-1, 4-5; s1: 0-1"
    assert blind["failed_jobs"] == "n8-blind-d0.1-s0-c001: MemoryError: out of memory"
    assert (perc["jobs_done"], perc["maps"], perc["map_indices"]) == (0, 0, None)
    assert perc["failed_jobs"] == "n8-perceptive-d0.1-s0-c000: no error recorded"
    lines = maps_run_section(rows)
    assert (
        "2 job(s) failed; each is listed with its error (a traceback's last line), and its maps are in no table."
        in lines[2]
    )
    assert (
        "| 8 | blind | 0.1 | 3 | 1 | 6 | s0: 0-1, 4-5; s1: 0-1 | n8-blind-d0.1-s0-c001: MemoryError: out of memory |"
        in lines
    )
    assert "| 8 | perceptive | 0.1 | 0 | 1 | 0 | - | n8-perceptive-d0.1-s0-c000: no error recorded |" in lines
    assert "No job failed." in maps_run_section([{**blind, "jobs_failed": 0, "failed_jobs": None}])[2]
    assert maps_run_section([]) == []
