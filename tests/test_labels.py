"""labels.json: one reader (keyshot_torch.sources.labels) for the synthetic-world reader and the scoring."""
from __future__ import annotations

import json

import pytest

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.sources.labels import check_labels, read_labels

LABELS = {"frames": 10, "fps": 10.0,
          "segments": [{"start": 0, "end": 4, "kind": "orbit", "item": 0},
                       {"start": 5, "end": 9, "kind": "revisit", "item": 0}],
          "revisits": [{"start": 5, "end": 9, "item": 0, "first_seen": [0, 4]}],
          "item_in_view": [0] * 10}


def write(tmp_path, labels) -> object:
    path = tmp_path / "labels.json"
    path.write_text(labels if isinstance(labels, str) else json.dumps(labels))
    return path


def test_a_written_labels_file_reads_back(tmp_path):
    assert read_labels(write(tmp_path, LABELS)) == LABELS
    minimal = {"frames": 10, "segments": LABELS["segments"]}
    assert read_labels(write(tmp_path, minimal)) == dict(minimal, revisits=[])


@pytest.mark.parametrize("change, message", [
    ({"frames": "10"}, "'frames': expected a positive integer"),
    ({"frames": True}, "'frames': expected a positive integer"),
    ({"fps": float("nan")}, "'fps': expected a frame rate > 0"),
    ({"fps": 0}, "'fps': expected a frame rate > 0"),
    ({"segments": {"start": 0}}, "'segments': expected a list"),
    ({"segments": [{"start": 0, "end": "9"}]}, r"'segments\[0\]': expected start 0"),
    ({"segments": [{"start": 0, "end": 12}]}, r"'segments\[0\]': expected start 0 and start <= end <= 9"),
    ({"segments": [{"start": 0, "end": 9, "kind": 3}]}, r"'segments\[0\]': expected a string kind"),
    ({"segments": [{"start": 0, "end": 9, "item": [1]}]}, r"'segments\[0\]': expected a string kind and an item"),
    ({"revisits": [{"start": "5", "end": 9, "item": 0}]}, r"'revisits\[0\]\.start': expected a frame index"),
    ({"revisits": [{"start": 7, "end": 5, "item": 0}]}, r"'revisits\[0\]': expected start <= end"),
    ({"revisits": [{"start": 5, "end": 9, "item": None}]}, r"'revisits\[0\]\.item': expected an item id"),
    ({"revisits": [{"start": 5, "end": 9, "item": 0, "first_seen": [0]}]}, r"first_seen': expected \[start, end\]"),
    ({"revisits": "none"}, "'revisits': expected a list"),
    ({"item_in_view": [0] * 9}, "'item_in_view': expected a list of 10 item ids"),
    ({"item_in_view": "0123456789"}, "'item_in_view': expected a list"),
])
def test_malformed_labels_name_the_key(tmp_path, change, message):
    with pytest.raises(FormatError, match=message):
        read_labels(write(tmp_path, dict(LABELS, **change)))


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"), ("[1, 2]", "expected a JSON object, got list"),
    ("{\"frames\": " + "9" * 5000 + "}", "not valid JSON"), ("[" * 100_000 + "]" * 100_000, "not valid JSON"),
])
def test_files_that_are_not_labels(tmp_path, text, message):
    with pytest.raises(FormatError, match=message):
        read_labels(write(tmp_path, text))
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_labels(tmp_path / "bin.json")
    with pytest.raises(InputError, match="labels file not found"):
        read_labels(tmp_path / "absent.json")
    with pytest.raises(FormatError, match="missing key 'segments'"):
        check_labels({"frames": 3})
