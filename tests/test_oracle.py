"""The immunity oracle (gradband.defence.oracle): exact answers on small ASCII maps, its policies
certified independently by gradband certify, its cores real conflicts, refusals."""

from __future__ import annotations

import builtins
from typing import Any

import numpy as np
import pytest

from gradband.attack.certify import certify
from gradband.attack.config import CertifyConfig
from gradband.attack.criteria import ValidationConfig
from gradband.defence.oracle import OracleConfig, immunity_oracle
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, parse_rows

pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")

BLIND, PERCEPTIVE, LOCAL = (EnvConfig(observation=o) for o in ("blind", "perceptive", "local"))
OPEN = parse_rows(["S....", ".....", ".....", ".....", "....G"])
#: One-cell-wide: every free cell but the ends is a cut cell, so every baffle blocks.
CORRIDOR = parse_rows(["S...G"])
ROOM = parse_rows(["S...#", ".#...", "...#.", "#....", "...#G"])


def _check(gm: Any, env: EnvConfig, length: int) -> Any:
    res = immunity_oracle(gm, env, OracleConfig(max_length=length, max_seconds=60))
    assert res.status in ("feasible", "infeasible"), res
    if res.status == "feasible":
        # independent check: the policy, as an agent, certified by gradband certify
        cert = certify(res.policy, gm, env, CertifyConfig(max_length=length))
        assert cert.certified and cert.examples == res.n_baffles
        assert res.clean_steps is not None and res.clean_steps <= 1.25 * gm.shortest_path_length(4)
        assert res.core == ()
    else:
        assert res.policy is None and res.core and res.core_minimal
    return res


def test_a_blind_agent_on_an_open_map_can_never_be_immune() -> None:
    """Blind: every baffle on its path traps it, and on an open map no path cell is a cut cell."""
    res = _check(OPEN, BLIND, 1)
    assert res.status == "infeasible"
    # each baffle of the core is one non-blocking cell
    assert all(len(cells) == 1 for cells in res.core)


def test_where_every_path_cell_is_a_cut_cell_even_a_blind_agent_is_immune() -> None:
    res = _check(CORRIDOR, BLIND, 2)
    assert res.status == "feasible" and res.n_baffles == 0 and res.n_blocking > 0


def test_the_local_view_can_be_immune_where_the_blind_view_cannot() -> None:
    assert _check(OPEN, LOCAL, 1).status == "feasible"


@pytest.mark.parametrize("env", [BLIND, PERCEPTIVE, LOCAL], ids=lambda e: e.observation)
def test_every_answer_is_checked(env: EnvConfig) -> None:
    _check(ROOM, env, 2)


def test_an_absolute_epsilon_is_a_step_bound() -> None:
    tight = OracleConfig(max_length=1, validation=ValidationConfig(epsilon=8.0), max_seconds=60)
    assert immunity_oracle(OPEN, LOCAL, tight).status == "feasible"  # a detour of 8 steps is shortest
    tighter = OracleConfig(max_length=1, validation=ValidationConfig(epsilon=7.0), max_seconds=60)
    assert immunity_oracle(OPEN, LOCAL, tighter).status == "infeasible"


def test_refusals(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match="longer than the 5 x 1 map"):
        immunity_oracle(CORRIDOR, BLIND, OracleConfig(max_length=6))
    with pytest.raises(ConfigError, match="greedy"):
        OracleConfig(validation=ValidationConfig(greedy=False))
    with pytest.raises(ConfigError, match="cannot be reached"):
        immunity_oracle(GridMap(np.array([[False, True, False]]), (0, 0), (2, 0)), BLIND, OracleConfig(max_length=1))
    with pytest.raises(ConfigError, match="lazy_share"):
        OracleConfig(lazy_share=2.0)
    real = builtins.__import__

    def no_ortools(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("ortools"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ortools)
    with pytest.raises(ConfigError, match=r"pip install 'gradband\[oracle\]'"):
        immunity_oracle(OPEN, BLIND)


def test_the_core_is_drawn(tmp_path: Any) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from gradband.report.defence_figures import plot_oracle_core

    res = immunity_oracle(OPEN, BLIND, OracleConfig(max_length=1, max_seconds=60))
    assert res.status == "infeasible"
    fig = Figure(figsize=(4, 4))
    FigureCanvasAgg(fig)
    ax = plot_oracle_core(fig.add_subplot(1, 1, 1), OPEN, res.core)
    assert len(ax.collections) >= len(res.core) and str(len(res.core)) in ax.get_title()
    fig.savefig(tmp_path / "core.png")
    assert (tmp_path / "core.png").stat().st_size > 0
