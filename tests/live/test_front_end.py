"""Perceiver: image -> VLM -> scene string -> embedding, the same string the map builder makes."""

from __future__ import annotations

import numpy as np

from tests.fixtures.annotator import ANSWER, annotator, png
from tests.perception.vlm.fake_servers import Reply, ScriptedServer, openai_body
from vlmgloc.config import preset
from vlmgloc.live import Perceiver
from vlmgloc.perception.parsing import parse_vlm_text
from vlmgloc.perception.scene import scene_string_from_annotation
from vlmgloc.semantic.encoder import HashingEncoder


def test_describe_gives_the_map_builders_string_and_its_embedding():
    config = preset("lab")
    encoder = HashingEncoder()
    with ScriptedServer([Reply(body=openai_body(ANSWER))]) as server:
        perceiver = Perceiver(annotator(server), config, encoder, ["cabinet", "chair"], None, "lab")
        observation = perceiver.describe(png(), stamp=12.5)
    expected = scene_string_from_annotation(parse_vlm_text(ANSWER, "lab").annotation, config.perception, None)
    assert observation.text == expected and "flammables cabinet" in expected
    assert observation.stamp == 12.5 and observation.capture_offset is None
    np.testing.assert_allclose(observation.embedding, encoder.encode([expected])[0])
    assert perceiver.last_info["status"] == "ok"


def test_failed_vlm_gives_none_and_annotations_work_without_a_vlm():
    with ScriptedServer(
        [Reply(status=400, body={"error": {"message": "no", "type": "invalid_request_error"}})]
    ) as server:
        perceiver = Perceiver(annotator(server, reask=False), preset("lab"), HashingEncoder(), None, None, "lab")
        assert perceiver.describe(png()) is None and perceiver.last_info["status"] == "failed"
    offline = Perceiver(None, preset("lab"), HashingEncoder(), None, None, "lab")
    empty = offline.observation({"objects": []}, 1.0)
    assert empty.text == "" and empty.embedding is None and not empty.has_embedding


def test_embeddings_are_cached_with_a_bound():
    class Counting(HashingEncoder):
        calls = 0

        def encode(self, texts):
            Counting.calls += len(texts)
            return super().encode(texts)

    perceiver = Perceiver(None, preset("lab"), Counting(), None, None, "lab")
    perceiver.builder.memo.capacity = 2  # the one memo: the builder's
    for text in ["a", "b", "a", "c", "a", "b"]:
        np.testing.assert_allclose(perceiver.embed(text), HashingEncoder().encode([text])[0])
    assert Counting.calls == 4  # a, b, c, then b again (dropped when c came in; a was used more recently)
    assert perceiver.embed("") is None
