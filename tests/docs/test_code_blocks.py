"""Every ```python block of README.md and docs/*.md runs.

Blocks are run in a namespace that holds the names the prose around them assumes (``dataset``,
``frames``, ``config``, ``encoder``, ``semantic_map``, ``seed``, ``raw_text``...), made from a small
generated room dataset, with a temporary working folder; one broken import or renamed function in
the docs fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks() -> list[tuple[str, int, str]]:
    blocks = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = path.read_text()
        for match in FENCE.finditer(text):
            line = text[: match.start()].count("\n") + 1
            blocks.append((path.relative_to(ROOT).as_posix(), line, match.group(1)))
    return blocks


BLOCKS = python_blocks()


def test_the_docs_have_python_blocks():
    assert len(BLOCKS) >= 5 and any(name == "docs/robot.md" for name, _, _ in BLOCKS)


@pytest.fixture(scope="module")
def namespace(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from tests.semantic.worlds import write_dataset
    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.maps import save_map
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import HashingEncoder

    root = tmp_path_factory.mktemp("docs")
    dataset = Dataset.open(write_dataset(root / "room", np.random.default_rng(0)))
    config = preset("lab")
    encoder = HashingEncoder()
    semantic_map = build_semantic_map(dataset, config, encoder)
    frames = dataset.sequence("mapping").load()
    save_map(dataset.map, root / "my_map.yaml")
    return {
        "np": np,
        "dataset": dataset,
        "config": config,
        "encoder": encoder,
        "semantic_map": semantic_map,
        "frames": frames,
        "frame": frames[0],
        "seed": 0,
        "workdir": root,
        "raw_text": '[{"box": [0, 0, 500, 500], "label": "red fire extinguisher", "perm": "S", "conf": 0.9}]',
    }


@pytest.mark.parametrize("name,line,code", BLOCKS, ids=[f"{n}:{line}" for n, line, _ in BLOCKS])
def test_code_block_runs(
    name: str, line: int, code: str, namespace: dict, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
):
    import shutil

    shutil.copy(namespace["workdir"] / "my_map.yaml", tmp_path)
    shutil.copy(namespace["workdir"] / "my_map.pgm", tmp_path)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"{name}:{line}", "exec"), dict(namespace))  # noqa: S102 (our own docs)
