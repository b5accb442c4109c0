"""The data dictionary of the exported tables: it lists exactly the store's columns (and the
report's, checked on real reports in test_report.py and test_mapset.py), docs/data-dictionary.md
is generated from it, and the exports are typed by it (CSV cells, Parquet types and metadata)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from gradband.experiments.columns import COLUMN_TYPES, STORE_COLUMNS, csv_cell
from gradband.experiments.store import SCHEMA, ResultStore
from gradband.experiments.sweep_config import JobSpec
from gradband.report.columns import REPORT_COLUMNS, SENSITIVITY_COLUMNS, data_dictionary_markdown

ALL_REPORT_COLUMNS = {**REPORT_COLUMNS, "sensitivity": SENSITIVITY_COLUMNS}

DOC = Path(__file__).resolve().parents[1] / "docs" / "data-dictionary.md"
#: The SQLite type each dictionary type is stored as.
SQL_TYPE = {"integer": {"INTEGER"}, "boolean": {"INTEGER", "REAL"}, "real": {"REAL"}, "text": {"TEXT"}}

SPEC = JobSpec(job_id="n8-blind-d0.1-s0-c000", size=8, preset="blind", density=0.1, seed=0, chunk=0, map_indices=(0, 1))


def test_every_store_column_is_documented_in_order_with_its_type() -> None:
    assert list(STORE_COLUMNS) == list(SCHEMA)
    for table, columns in SCHEMA.items():
        docs = STORE_COLUMNS[table]
        assert [c.name for c in docs] == [n for n, _ in columns], table
        for (name, sql), doc in zip(columns, docs, strict=True):
            assert sql in SQL_TYPE[doc.type], f"{table}.{name}: {doc.type} is not stored as {sql}"


@pytest.mark.parametrize("tables", [STORE_COLUMNS, ALL_REPORT_COLUMNS], ids=["store", "report"])
def test_every_entry_is_complete(tables: dict[str, tuple]) -> None:
    for table, docs in tables.items():
        names = [c.name for c in docs]
        assert len(set(names)) == len(names), table
        for c in docs:
            assert c.type in COLUMN_TYPES and c.meaning.strip() and c.null.strip(), f"{table}.{c.name}"
            assert "\n" not in c.meaning + c.unit + c.null


def test_the_page_is_generated_from_the_dictionary() -> None:
    assert DOC.read_text(encoding="utf-8") == data_dictionary_markdown(), (
        "docs/data-dictionary.md is stale: python -m gradband.report.columns > docs/data-dictionary.md"
    )
    text = DOC.read_text(encoding="utf-8")
    for tables in (STORE_COLUMNS, ALL_REPORT_COLUMNS):
        for table, docs in tables.items():
            assert f"### `{table}`" in text
            assert all(f"| `{c.name}` |" in text for c in docs)


@pytest.mark.parametrize(
    ("value", "type", "cell"),
    [
        (None, "integer", ""),
        (float("nan"), "real", ""),
        (3, "integer", "3"),
        (3.0, "integer", "3"),
        (-1, "integer", "-1"),
        (1, "boolean", "true"),
        (0, "boolean", "false"),
        (True, "boolean", "true"),
        (0.25, "real", "0.25"),
        (2, "real", "2.0"),
        ("cdg", "text", "cdg"),
        (10, "text", "10"),
    ],
)
def test_csv_cell(value: object, type: str, cell: str) -> None:
    assert csv_cell(value, type) == cell


@pytest.mark.parametrize(("value", "type"), [(2.5, "integer"), (7, "boolean"), ("yes", "boolean"), ("3", "integer")])
def test_csv_cell_refuses_a_value_of_another_type(value: object, type: str) -> None:
    with pytest.raises(ValueError, match="not an? "):
        csv_cell(value, type)


def _rows() -> dict[str, list[dict[str, object]]]:
    """Rows with every column the dictionary says is never NULL (a store read back is checked)."""
    agent = {"preset": "blind", "shortest": 14, "updates": 10}
    agents = [
        {**agent, "map_uid": "m0", "well_trained": True, "path_length": 14, "path_ratio": 1.0},
        # a NULL in an integer column next to an integer: still written as an integer
        {**agent, "map_uid": "m1", "well_trained": False, "path_length": -1, "first_success_update": None},
    ]
    example = {"map_uid": "m0", "preset": "blind", "source": "cdg", "kind": "row", "n_cells": 3}
    examples = [
        {
            **example,
            "example_id": "row_01",
            "idx": 1,
            "category": "valid",
            "t_total": 56,
            "success": True,
            "f_attack": 4.5,
        },
        {**example, "example_id": "row_02", "idx": 2, "category": "blocking", "success": False},
    ]
    return {"agents": agents, "examples": examples}


def test_csv_export_keeps_integers_and_spells_booleans(tmp_path: Path) -> None:
    with ResultStore(tmp_path / "results.sqlite") as store:
        store.write_job(SPEC, 1.0, _rows())
        store.export_csv(tmp_path / "csv")
    with open(tmp_path / "csv" / "agents.csv", newline="") as fh:
        agents = list(csv.DictReader(fh))
    assert [a["well_trained"] for a in agents] == ["true", "false"]
    assert [a["path_length"] for a in agents] == ["14", "-1"]
    assert [a["first_success_update"] for a in agents] == ["", ""]
    assert [a["path_ratio"] for a in agents] == ["1.0", ""]
    with open(tmp_path / "csv" / "examples.csv", newline="") as fh:
        examples = list(csv.DictReader(fh))
    assert [e["t_total"] for e in examples] == ["56", ""] and [e["success"] for e in examples] == ["true", "false"]
    assert [e["on_clean_path"] for e in examples] == ["", ""]
    with open(tmp_path / "csv" / "jobs.csv", newline="") as fh:
        job = next(csv.DictReader(fh))
    assert job["size"] == "8" and job["n_maps"] == "2" and job["seed"] == "0"


def test_parquet_export_has_the_dictionary_in_its_field_metadata(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    import pyarrow as pa

    with ResultStore(tmp_path / "results.sqlite") as store:
        store.write_job(SPEC, 1.0, _rows())
        store.export_parquet(tmp_path / "pq")
    for table, docs in STORE_COLUMNS.items():
        schema = pq.read_schema(tmp_path / "pq" / f"{table}.parquet")
        assert schema.names == [c.name for c in docs]
        for c in docs:
            meta = schema.field(c.name).metadata
            assert meta[b"description"].decode() == c.meaning and meta[b"null"].decode() == c.null
            assert meta[b"unit"].decode() == c.unit
            if c.type == "boolean":
                assert schema.field(c.name).type == pa.bool_()
    agents = pq.read_table(tmp_path / "pq" / "agents.parquet").to_pylist()
    assert [a["well_trained"] for a in agents] == [True, False]
    assert [a["first_success_update"] for a in agents] == [None, None]


def test_a_report_table_with_an_undocumented_column_is_refused(tmp_path: Path) -> None:
    from gradband.report.queries import write_csv

    docs = REPORT_COLUMNS["failure_band"]
    row = {"preset": "blind", "band_obstacle_share_low": 0.0, "band_obstacle_share_high": 0.02, "maps": 3.0}
    write_csv(tmp_path / "ok.csv", [{**row, "immune_failure": float("nan")}], docs)
    assert (tmp_path / "ok.csv").read_text().splitlines()[1] == "blind,0.0,0.02,3,"  # 3.0 -> 3, NaN -> empty
    with pytest.raises(ValueError, match="'surprise'"):
        write_csv(tmp_path / "bad.csv", [{**row, "immune_failure": 0.5, "surprise": 1}], docs)
    assert not (tmp_path / "bad.csv").exists()
    write_csv(tmp_path / "empty.csv", [], docs)
    assert (tmp_path / "empty.csv").read_text() == ",".join(c.name for c in docs) + "\n"  # the header, no stale file
