"""read_mapping: YAML and JSON mappings, and one clear path:line error for each way a file can be wrong."""

from __future__ import annotations

import pytest

from vlmgloc.errors import ConfigError, MapError
from vlmgloc.files import read_mapping


def test_reads_yaml_and_json_mappings(tmp_path):
    (tmp_path / "a.yaml").write_text("x: 1\ny: [1, 2]\n")
    (tmp_path / "b.json").write_text('{"x": 1}')
    (tmp_path / "boxes").write_text('{"img.png": []}')
    (tmp_path / "empty.yaml").write_text("")
    assert read_mapping(tmp_path / "a.yaml", ConfigError) == {"x": 1, "y": [1, 2]}
    assert read_mapping(tmp_path / "b.json", ConfigError) == {"x": 1}
    assert read_mapping(tmp_path / "boxes", ConfigError, file_format="json") == {"img.png": []}
    assert read_mapping(tmp_path / "empty.yaml", ConfigError, empty_ok=True) == {}


def test_each_bad_file_is_one_error_of_the_callers_type_with_path_and_line(tmp_path):
    with pytest.raises(MapError, match="map YAML not found"):
        read_mapping(tmp_path / "missing.yaml", MapError, what="map YAML")
    (tmp_path / "bad.yaml").write_text("a: 1\nb: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:3: not valid YAML") as error:
        read_mapping(tmp_path / "bad.yaml", ConfigError)
    assert error.value.line == 3
    (tmp_path / "bad.json").write_text('{\n"a": 1,\n}')
    with pytest.raises(ConfigError, match=r"bad.json:3: not valid JSON"):
        read_mapping(tmp_path / "bad.json", ConfigError)
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="config must be a mapping, got list"):
        read_mapping(tmp_path / "list.yaml", ConfigError, what="config")
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(ConfigError, match="got NoneType"):
        read_mapping(tmp_path / "empty.yaml", ConfigError)
    (tmp_path / "binary.yaml").write_bytes(b"a: caf\xe9\n")
    with pytest.raises(MapError, match="not UTF-8 text \\(byte 0xe9 at offset 6\\)"):
        read_mapping(tmp_path / "binary.yaml", MapError)
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ConfigError, match="nested too deeply"):
        read_mapping(tmp_path / "deep.json", ConfigError)
