"""`io.append_jsonl` / `read_jsonl`: the resumable logs of long runs. A kill in the middle of
an append leaves a torn last line, which is never read back as a record and is cut off before
the next append; damage anywhere else is an error, not an interruption."""

import json

import pytest

from unireflex_drake.io import append_jsonl, read_jsonl


def test_records_round_trip_with_non_finite_numbers(tmp_path):
    path = tmp_path / "log.jsonl"
    records = [{"index": i, "value": v} for i, v in enumerate([1.5, float("inf"), -2])]
    for r in records:
        append_jsonl(path, r)
    assert read_jsonl(path) == records
    assert read_jsonl(tmp_path / "missing.jsonl") == []


def test_a_torn_last_line_is_not_a_record_and_is_cut_before_the_next_append(tmp_path):
    path = tmp_path / "log.jsonl"
    append_jsonl(path, {"index": 0})
    append_jsonl(path, {"index": 1})
    whole = path.read_bytes()
    path.write_bytes(whole + json.dumps({"index": 2, "long": "x" * 50}).encode()[:23])  # killed
    assert read_jsonl(path) == [{"index": 0}, {"index": 1}]
    assert path.read_bytes() != whole  # without repair nothing is changed
    assert read_jsonl(path, repair=True) == [{"index": 0}, {"index": 1}]
    assert path.read_bytes() == whole
    append_jsonl(path, {"index": 2})
    assert [r["index"] for r in read_jsonl(path)] == [0, 1, 2]


def test_a_damaged_inner_line_is_an_error_naming_it(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_bytes(b'{"index": 0}\n{"ind\n{"index": 2}\n')
    with pytest.raises(ValueError, match=r"log.jsonl: line 2 is not a JSON record"):
        read_jsonl(path)
