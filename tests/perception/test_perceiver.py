"""One image through a loopback OpenAI-compatible server: ask, lenient parse, re-ask, depth fill."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from PIL import Image

from tests.fixtures.annotator import ANSWER, annotator, png
from tests.perception.vlm.fake_servers import Reply, ScriptedServer, openai_body
from vlmgloc.errors import VlmGlocError
from vlmgloc.perception.annotations import LabAnnotation
from vlmgloc.perception.perceiver import ImageAnnotator
from vlmgloc.perception.vlm import make_backend
from vlmgloc.perception.vlm.client import VlmClient
from vlmgloc.perception.vlm.prompts import REASK_SUFFIX


def test_lab_image_is_parsed_and_depth_filled():
    depth = np.full((20, 40), 2.0)
    depth[:, 20:] = 4.0
    with ScriptedServer([Reply(body=openai_body(ANSWER))]) as server:
        result = annotator(server).annotate(png(), depth)
        sent = server.requests[0].body
    assert result.status == "ok" and isinstance(result.annotation, LabAnnotation)
    labels = {o.label: o.depth_m for o in result.annotation.objects}
    assert labels == {"yellow flammables cabinet": 2.0, "black mesh office chair": 4.0}
    assert "data:image/png;base64," + base64.b64encode(png()).decode() in json.dumps(sent)  # the bytes as given


def test_garbage_is_asked_again_once():
    with ScriptedServer(
        [Reply(body=openai_body("I cannot see anything useful {")), Reply(body=openai_body(ANSWER))]
    ) as server:
        result = annotator(server).annotate(png())
        prompts = [json.dumps(r.body) for r in server.requests]
    assert result.status == "ok" and len(prompts) == 2
    assert json.dumps(REASK_SUFFIX)[1:-1][:20] in prompts[1]


def test_failed_request_gives_no_annotation():
    with ScriptedServer(
        [Reply(status=400, body={"error": {"message": "bad image", "type": "invalid_request_error"}})]
    ) as server:
        result = annotator(server, reask=False).annotate(png())
    assert result.annotation is None and result.status == "failed" and result.info["failure"]


def test_grocery_needs_a_detector():
    with ScriptedServer([Reply(body=openai_body(ANSWER))]) as server:
        with pytest.raises(VlmGlocError, match="detector"):
            ImageAnnotator(VlmClient(make_backend("openai", base_url=server.url + "/v1")), "grocery")


SHELF = [[100, 50, 900, 300], [100, 350, 900, 600], [100, 650, 900, 950]]


def test_grocery_crops_are_named_back_to_their_boxes(tmp_path):
    import re

    from vlmgloc.perception.annotations import GroceryAnnotation
    from vlmgloc.perception.detector import BoxesFromFile

    def name_every_crop(record, _index):
        n = int(re.search(r"a grid of (\d+) product images", json.dumps(record.body)).group(1))
        products = [
            {"id": f"C{k}", "product_name": f"Product {k}", "brand": "Laxmi", "category": "Lentils", "is_blurry": False}
            for k in range(n)
        ]
        products.append({"id": "C99", "product_name": "ghost", "brand": None, "category": None, "is_blurry": False})
        return Reply(body=openai_body(json.dumps({"products": products, "suitable_for_localization": True})))

    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"shelf.png": SHELF}))
    image = Image.new("RGB", (80, 40), (200, 180, 90))
    depth = np.full((40, 80), 3.0)
    depth[:, :40] = 1.5
    with ScriptedServer(name_every_crop) as server:
        backend = make_backend("openai", model="loopback-vl", base_url=server.url + "/v1", timeout_s=5.0)
        result = ImageAnnotator(
            VlmClient(backend), "grocery", detector=BoxesFromFile(boxes), max_crops_per_grid=2
        ).annotate(image, depth, key="shelf.png")
        assert server.hits == 2  # three crops, two per grid
        empty = ImageAnnotator(VlmClient(backend), "grocery", detector=BoxesFromFile(boxes)).annotate(
            image, key="x.png"
        )
    assert isinstance(result.annotation, GroceryAnnotation) and result.annotation.suitable_for_localization
    assert [p.id for p in result.annotation.products] == ["C0", "C1", "C2"]
    assert [list(p.box) for p in result.annotation.products] == SHELF
    assert [p.depth_m for p in result.annotation.products] == [
        1.5,
        1.5,
        3.0,
    ]  # the middle box: 12 of 20 columns at 1.5 m
    assert empty.annotation == GroceryAnnotation((), suitable_for_localization=False)
