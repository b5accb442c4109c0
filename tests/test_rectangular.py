"""Rectangular maps (H != W) through every stage: environment (single and vectorised), training,
value map, CDG ((H - 1) + (W - 1) examples: rows and columns), validation, defences, result rows.

Two shapes, each the transpose of the other: 6 rows x 9 columns and 9 rows x 6 columns, so a
swapped height and width anywhere shows up as a wrong shape, an index error or a wrong count.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import value_map
from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.config import BaselineConfig
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError
from gradband.experiments.pipeline import run_pipeline
from gradband.experiments.sweep_config import SweepConfig
from gradband.world.env import EnvConfig, GridPathEnv
from gradband.world.maps import GridMap, moves_for, parse_rows
from gradband.world.vec_env import VecGridEnv

torch.set_num_threads(1)

#: 6 high x 9 wide: start top-left, destination bottom-right, a wall with a gap.
WIDE_ROWS = [
    "S........",
    ".........",
    "...#.....",
    "...#..#..",
    "...#..#..",
    "......#.G",
]


def wide() -> GridMap:
    return parse_rows(WIDE_ROWS)


def tall() -> GridMap:
    """The transpose of :func:`wide`: 9 high x 6 wide."""
    w = wide()
    return GridMap(w.obstacles.T.copy(), (w.start[1], w.start[0]), (w.goal[1], w.goal[0]), name="tall")


SHAPES = {"6x9": wide, "9x6": tall}


@pytest.fixture(params=sorted(SHAPES))
def gm(request: pytest.FixtureRequest) -> GridMap:
    return SHAPES[request.param]()


def greedy_actions(gm: GridMap, connectivity: int = 4) -> list[int]:
    """A shortest path from start to destination as actions (steepest descent of the BFS field)."""
    dist = gm.distance_field(connectivity)
    moves = moves_for(connectivity)
    x, y = gm.start
    actions = []
    while (x, y) != gm.goal:
        for a, (dx, dy) in enumerate(moves):
            nx, ny = x + dx, y + dy
            if 0 <= nx < gm.width and 0 <= ny < gm.height and dist[ny, nx] == dist[y, x] - 1:
                actions.append(a)
                x, y = nx, ny
                break
        else:  # pragma: no cover - the map is solvable
            raise AssertionError("no descending move")
    return actions


def test_shapes_are_what_the_test_means() -> None:
    assert wide().shape == (6, 9) and (wide().height, wide().width) == (6, 9)
    assert tall().shape == (9, 6) and tall().goal == (5, 8)
    assert wide().shortest_path_length() == tall().shortest_path_length() == 13


# ---------------------------------------------------------------------------------------------
# Environments
# ---------------------------------------------------------------------------------------------
def test_grid_path_env_on_a_rectangular_map(gm: GridMap) -> None:
    env = GridPathEnv(gm, EnvConfig(observation="perceptive"))
    obs, info = env.reset(seed=0)
    assert list(env.observation_space.nvec[:2]) == [gm.width, gm.height]
    assert env.max_steps == 4 * (gm.height + gm.width)
    assert tuple(obs[:2]) == gm.start and info["position"] == gm.start
    actions = greedy_actions(gm)
    for t, a in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(a)
        assert env.observation_space.contains(obs)
        assert terminated == (t == len(actions) - 1) and not truncated
    assert info["reached"] and info["position"] == gm.goal and info["steps"] == gm.shortest_path_length()
    # The far edges: x = W - 1 and y = H - 1 are the last cells; moving beyond them collides.
    env.reset()
    env._pos = np.array([gm.width - 1, 0])  # top-right corner (free in both maps)
    _, _, _, _, info = env.step(1)  # right
    assert info["collided"] and info["position"] == (gm.width - 1, 0)
    env._pos = np.array([0, gm.height - 1])  # bottom-left corner (free in both maps)
    _, _, _, _, info = env.step(2)  # down
    assert info["collided"] and info["position"] == (0, gm.height - 1)


def test_vec_env_matches_the_single_env_on_a_rectangular_map(gm: GridMap) -> None:
    config = EnvConfig(observation="perceptive")
    venv = VecGridEnv([gm, gm], 2, config)
    assert (venv.height, venv.width) == gm.shape and venv.num_envs == 4
    single = GridPathEnv(gm, config)
    single.reset()
    obs = venv.reset()
    assert (obs[:, :2] == np.array(gm.start)).all()
    actions = greedy_actions(gm)
    for a in actions:
        o1, r1, term1, _, _ = single.step(a)
        step = venv.step(np.full(venv.num_envs, a))
        assert np.allclose(step.reward, r1, atol=1e-6)
        assert (step.final_obs == o1).all()
        assert (step.terminated == term1).all()
    assert step.reached.all() and (step.steps == len(actions)).all()


def test_vec_env_refuses_mixed_shapes() -> None:
    with pytest.raises(ConfigError, match="one size"):
        VecGridEnv([wide(), tall()])


# ---------------------------------------------------------------------------------------------
# Training, value map, CDG
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["perceptive", "blind"])
def test_training_and_value_map_on_a_rectangular_map(gm: GridMap, preset: str) -> None:
    config = EnvConfig(observation=preset)  # type: ignore[arg-type]
    model, report = train_agents([gm], config, TrainConfig(max_seconds=10.0, max_updates=600, seed=0))
    assert report.shortest[0] == gm.shortest_path_length()
    assert report.seconds <= 10.0 + 5.0
    values = value_map(model, [gm], config)
    assert values.shape == (1, gm.height, gm.width)
    assert np.isfinite(values).all()
    if report.solved[0]:  # a trained critic values the destination above the start
        assert values[0, gm.goal[1], gm.goal[0]] > values[0, gm.start[1], gm.start[0]]
    result = generate_examples(gm, values[0])
    assert len(result.examples) == (gm.height - 1) + (gm.width - 1)


def test_cdg_has_one_example_per_row_and_column(gm: GridMap) -> None:
    result = generate_examples(gm, synthetic_value_map(gm))
    h, w = gm.shape
    assert len(result.examples) == (h - 1) + (w - 1)
    rows = [e for e in result.examples if e.kind == "row"]
    cols = [e for e in result.examples if e.kind == "column"]
    assert [e.index for e in rows] == list(range(1, h))
    assert [e.index for e in cols] == list(range(1, w))
    for e in result.examples:
        assert e.obstacles.shape == (h, w)
        for x, y in e.cells:
            assert 0 <= x < w and 0 <= y < h
            assert (y == e.index) if e.kind == "row" else (x == e.index)
    assert result.band.mask(h, w).shape == (h, w)


# ---------------------------------------------------------------------------------------------
# The whole pipeline
# ---------------------------------------------------------------------------------------------
SMALL = SweepConfig(
    train=TrainConfig(max_seconds=8.0, max_updates=400),
    baseline=BaselineConfig(exhaustive_sample=10),
    defence=DefenceConfig(max_seconds=3.0, max_updates=30),
)


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_pipeline_runs_every_stage_on_a_rectangular_map(shape: str) -> None:
    gm = SHAPES[shape]()
    maps = [gm, gm.with_obstacles([(2, 0)], name="variant")]
    rows = run_pipeline(f"rect-{shape}", maps, ["a", "b"], "perceptive", 0, SMALL)
    h, w = gm.shape
    assert [(r["height"], r["width"]) for r in rows["maps"]] == [(h, w)] * 2
    assert [(r["start_x"], r["start_y"], r["goal_x"], r["goal_y"]) for r in rows["maps"]] == [(*gm.start, *gm.goal)] * 2
    assert all(r["size"] == max(h, w) for r in rows["maps"])
    assert len(rows["agents"]) == 2
    cdg = [r for r in rows["attacks"] if r["source"] == "cdg"]
    assert [r["n_examples"] for r in cdg] == [(h - 1) + (w - 1)] * 2
    assert {r["source"] for r in rows["attacks"]} == {"cdg", "random", "exhaustive"}
    cdg_examples = [r for r in rows["examples"] if r["source"] == "cdg"]
    assert len(cdg_examples) == 2 * ((h - 1) + (w - 1))
    assert sum(r["kind"] == "row" for r in cdg_examples) == 2 * (h - 1)
    for r in rows["examples"]:
        if r["final_x"] is not None:
            assert 0 <= r["final_x"] < w and 0 <= r["final_y"] < h
    assert {r["method"] for r in rows["defences"]} == {"gb", "traditional", "gr"}
    assert len(rows["defences"]) == 3 * 2
    # The second map's clean path runs along row 0, so CDG finds successful examples and every
    # defence is trained and judged on some (the 1:N protocol on a rectangular map).
    assert all(any(r["n_test"] for r in rows["defences"] if r["method"] == m) for m in ("gb", "traditional", "gr"))
    assert {r["stage"] for r in rows["timings"]} >= {"train", "cdg", "validate", "defence_gb"}


def test_pipeline_refuses_maps_of_two_shapes() -> None:
    with pytest.raises(ConfigError, match="one \\(height, width\\)"):
        run_pipeline("mixed", [wide(), tall()], ["a", "b"], "blind", 0, SMALL)
