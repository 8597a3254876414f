"""Reading rerun recordings back, for the tests of the recordings and of the viewer."""

import os

import cv2
import numpy as np
from rerun.chunk import RrdReader


def read_entities(path) -> dict[str, list[dict]]:
    """Entity path -> its rows (column name -> value), static rows first, then by step."""
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names}
        entity = str(chunk.entity_path).lstrip("/")
        rows.setdefault(entity, []).extend(
            {name: values[i] for name, values in columns.items()} for i in range(chunk.num_rows)
        )
    for entity_rows in rows.values():
        entity_rows.sort(key=lambda row: -1 if row.get("step") is None else row["step"])
    return rows


def timed(rows: list[dict], column: str) -> dict[int, object]:
    """step -> the column's value, for the rows that carry the column."""
    return {
        row["step"]: row[column]
        for row in rows
        if row.get("step") is not None and row.get(column) is not None
    }


def decode_png(blob) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_UNCHANGED)


def assert_no_staging_files(folder):
    assert not [p for p in os.listdir(folder) if p.startswith(".")], "a temporary file was left behind"
