"""Sweeps of agents gradband does not train per map (the sweep's ``agents``, ours): jobs named after
the agent, every stage but training, defences through the agent's own algorithm, the report, and
bad specs refused before any work."""

from __future__ import annotations

from pathlib import Path

import pytest

from generalist_helpers import TINY
from gradband.agents import generalist as G
from gradband.agents.loading import AgentOptions, agent_label
from gradband.errors import ConfigError
from gradband.experiments.pipeline import run_job
from gradband.experiments.store import ResultStore
from gradband.experiments.sweep import run_sweep
from gradband.experiments.sweep_config import expand_jobs, load_sweep_config, to_toml
from gradband.world.env import EnvConfig


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    agent, report = G.train_generalist(TINY, EnvConfig(observation="local"))
    path = tmp_path_factory.mktemp("agents") / "tiny-gen"
    G.save_generalist(agent, path, report)
    return path


def _config(tmp_path: Path, agents: list[str], **extra: object) -> object:
    lines = [
        "presets = []",
        "agents = [" + ", ".join(f'"{a}"' for a in agents) + "]",
        "sizes = [6]",
        "densities = [0.05]",
        "maps_per_size = 4",
        "maps_per_job = 4",
        'defences = ["gb", "gr"]',
        'attacks = ["cdg", "cdg-path", "certify"]',
        "[defence]",
        "max_updates = 40",
        "[execution]",
        "workers = 1",
    ]
    lines += [f"{k} = {v!r}".replace("'", '"') for k, v in extra.items()]
    path = tmp_path / "sweep.toml"
    path.write_text("\n".join(lines) + "\n")
    return load_sweep_config(path)


def test_agent_labels() -> None:
    assert agent_label("results/generalist/agents/gradband-r2") == "gradband-r2"
    assert agent_label("results/generalist/agents/gradband-r2/") == "gradband-r2"
    assert agent_label("sb3:models/ppo r2.zip") == "ppo-r2"
    assert agent_label("py:gradband.agents.planner:LocalPlanner") == "LocalPlanner"


def test_jobs_are_named_after_the_agent_and_the_config_round_trips(tmp_path: Path, gen_dir: Path) -> None:
    config = _config(tmp_path, [str(gen_dir)])
    jobs = expand_jobs(config)  # type: ignore[arg-type]
    assert [j.job_id for j in jobs] == ["n6-tiny-gen-d0.05-s0-c000"]
    assert config.agent_spec("tiny-gen") == str(gen_dir)  # type: ignore[attr-defined]
    again = tmp_path / "again.toml"
    again.write_text(to_toml(config))  # type: ignore[arg-type]
    assert load_sweep_config(again) == config


def test_a_job_runs_every_stage_but_training(tmp_path: Path, gen_dir: Path) -> None:
    config = _config(tmp_path, [str(gen_dir)])
    (job,) = expand_jobs(config)  # type: ignore[arg-type]
    rows = run_job(job, config)  # type: ignore[arg-type]
    assert {r["preset"] for r in rows["agents"]} == {"tiny-gen"}
    assert all(r["updates"] == 0 and r["critic_converged"] is None for r in rows["agents"])
    assert {r["source"] for r in rows["attacks"]} == {"cdg", "cdg-path", "random", "exhaustive"}
    solved = [r for r in rows["agents"] if r["well_trained"]]
    assert len(rows["certification"]) == len(solved) > 0
    assert {r["method"] for r in rows["defences"]} == {"gb"}  # gr needs gradband's per-map trainer
    assert len(rows["defences"]) == 4
    for r in rows["defences"]:
        assert (r["retention"] is None) == (r["immune_fair"] is None and r["seconds_per_map"] is None)


def test_a_sweep_of_an_agent_and_its_report(tmp_path: Path, gen_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = _config(tmp_path, [str(gen_dir)])
    run = run_sweep(config, tmp_path / "run", progress=False)  # type: ignore[arg-type]
    with ResultStore(run / "results.sqlite") as s:
        assert [tuple(r) for r in s.query("SELECT status FROM jobs")] == [("done",)]
        assert [tuple(r) for r in s.query("SELECT DISTINCT preset FROM agents")] == [("tiny-gen",)]
    from cli_helpers import run as cli

    code, _, err = cli(capsys, "report", run)
    assert code == 0, err
    assert "tiny-gen" in (run / "report.md").read_text()


def test_bad_agents_are_refused_before_any_work(tmp_path: Path, gen_dir: Path) -> None:
    with pytest.raises(ConfigError, match="no such checkpoint directory"):
        run_sweep(_config(tmp_path, [str(tmp_path / "missing")]), tmp_path / "r1", progress=False)  # type: ignore[arg-type]
    assert not (tmp_path / "r1").exists()
    with pytest.raises(ConfigError, match="algo"):
        run_sweep(_config(tmp_path, ["sb3:x.zip"]), tmp_path / "r2", progress=False)  # type: ignore[arg-type]
    assert not (tmp_path / "r2").exists()
    with pytest.raises(ConfigError, match="share the name 'tiny-gen'"):
        _config(tmp_path, [str(gen_dir), str(gen_dir) + "/"])
    with pytest.raises(ConfigError, match="view_radius must be an integer"):
        AgentOptions(view_radius=0)
    planner = "py:gradband.agents.planner:LocalPlanner"
    with pytest.raises(ConfigError, match="needs the agent's value map"):
        run_sweep(_config(tmp_path, [planner]), tmp_path / "r3", progress=False)  # type: ignore[arg-type]
    assert not (tmp_path / "r3").exists()
