"""The category enums are their strings: YAML, JSON and CLI values keep working; bad values list the choices."""

from __future__ import annotations

import json

import pytest
import yaml

from vlmgloc.categories import SEMANTIC_METHODS, Domain, Method, Perm, RangeMode, choices
from vlmgloc.config import Config, save_config
from vlmgloc.errors import AnnotationError
from vlmgloc.perception.annotations import empty_annotation
from vlmgloc.perception.parsing import normalize_perm


def test_members_are_their_strings():
    assert Domain.LAB == "lab" and f"{Domain.GROCERY}" == "grocery" and str(Method.AMCL) == "amcl"
    assert {"lab": 1}[Domain.LAB] == 1 and json.dumps({Domain.LAB: Perm.QUASI_STATIC}) == '{"lab": "QS"}'
    assert [m.value for m in Method] == ["vlmgloc", "amcl", "fcs"] and Method.AMCL not in SEMANTIC_METHODS
    assert [p.tag for p in Perm] == ["Static", "Quasi-Static", "Dynamic"]
    assert choices(Domain) == "lab or grocery" and choices(RangeMode) == "reweight or rerank"


def test_config_fields_read_plain_strings_and_write_them_back(tmp_path):
    config = Config.model_validate({"semantic": {"range_mode": "rerank"}})
    assert config.semantic.range_mode is RangeMode.RERANK
    path = save_config(config, tmp_path / "config.yaml")
    assert yaml.safe_load(path.read_text())["semantic"]["range_mode"] == "rerank"
    with pytest.raises(ValueError, match="reweight"):
        Config.model_validate({"semantic": {"range_mode": "sideways"}})


def test_perm_spellings_map_to_the_enum_and_unknown_domains_are_errors():
    assert normalize_perm("[Quasi-Static]") is Perm.QUASI_STATIC and normalize_perm("fixed") is Perm.STATIC
    assert normalize_perm("sometimes") is None
    with pytest.raises(AnnotationError, match="lab or grocery"):
        empty_annotation("kitchen")
