"""One image in, one parsed and depth-filled annotation out: the VLM step shared by ``annotate`` and the live core.

:func:`ask_parsed` is the request -> lenient parse -> re-ask-once step; :class:`ImageAnnotator`
wraps it for a single camera image (lab: the whole frame; grocery: the detector's crops in grids,
each named product mapped back to its box) and fills ``depth_m`` from a depth image. Turning the
annotation into a scene string and an embedding (what the filter needs) is
``vlmgloc.live.Perceiver``, one layer up, because it needs the encoder and the filter's types.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.categories import Domain, choices
from vlmgloc.data.depth import box_depth
from vlmgloc.errors import VlmGlocError
from vlmgloc.perception.annotations import Annotation, GroceryAnnotation, GroceryProduct, LabAnnotation
from vlmgloc.perception.detector import Detector
from vlmgloc.perception.parsing import MAX_ITEMS_PER_ANSWER, ParseResult, parse_vlm_text
from vlmgloc.perception.vlm.base import ImageInput
from vlmgloc.perception.vlm.client import Answer, VlmClient

__all__ = ["ask_parsed", "needs_reask", "with_depth", "ImageAnnotator", "ImageAnnotation"]

log = logging.getLogger(__name__)


def needs_reask(result: ParseResult) -> bool:
    """True when nothing trustworthy was parsed: no item kept and something was wrong.

    A clean empty answer (``[]``, or no products and not suitable) is a real answer, not a failure.
    """
    return result.kept == 0 and bool(result.problems)


def ask_parsed(
    client: VlmClient,
    images: list[Any],
    prompt: str,
    domain: str,
    schema: dict[str, Any] | None,
    reask: bool = True,
    max_items: int = MAX_ITEMS_PER_ANSWER,
) -> tuple[Answer, ParseResult | None, bool]:
    """Ask, parse leniently (at most ``max_items`` objects kept), and ask once more if nothing trustworthy
    came back.

    Returns ``(answer, parse or None when the request failed, whether it re-asked)``.
    """
    from vlmgloc.perception.vlm.prompts import REASK_SUFFIX

    answer = client.ask(images, prompt, schema)
    if not answer.ok:
        return answer, None, False
    result = parse_vlm_text(answer.text, domain, max_items=max_items)
    if not (reask and needs_reask(result)):
        return answer, result, False
    second = client.ask(images, prompt + REASK_SUFFIX, schema)
    if not second.ok:
        return answer, result, True
    return second, parse_vlm_text(second.text, domain, max_items=max_items), True


def with_depth(annotation: Annotation, depth: NDArray[np.floating] | None) -> Annotation:
    """The annotation with each boxed item's ``depth_m`` measured from ``depth`` (kept where none is valid)."""
    if depth is None:
        return annotation
    if isinstance(annotation, LabAnnotation):
        return LabAnnotation(
            tuple(
                replace(o, depth_m=box_depth(depth, o.box) or o.depth_m) if o.box is not None else o
                for o in annotation.objects
            )
        )
    return GroceryAnnotation(
        tuple(
            replace(p, depth_m=box_depth(depth, p.box) or p.depth_m) if p.box is not None else p
            for p in annotation.products
        ),
        suitable_for_localization=annotation.suitable_for_localization,
    )


@dataclass(frozen=True)
class ImageAnnotation:
    """What the VLM made of one image.

    Attributes:
        annotation: the parsed annotation, or None when the request or the parse failed.
        status: ``"ok"``, ``"partial"`` (items dropped while parsing) or ``"failed"``.
        info: backend, latency, kept/dropped counts, failure reason.
    """

    annotation: Annotation | None
    status: str
    info: dict[str, Any] = field(default_factory=dict)


class ImageAnnotator:
    """Sends one camera image to a VLM and returns its parsed annotation.

    Args:
        client: the VLM client (back end behind the cache and retrier).
        domain: ``"lab"`` (whole frame, lab prompt) or ``"grocery"`` (detector crops in grids).
        detector: grocery only: the product detector (``perception.detector``).
        prompt_path: a prompt file replacing the packaged one.
        structured: send the answer's JSON schema.
        reask: ask once more when nothing trustworthy could be parsed.
        tile_px / max_crops_per_grid / crop_pad: grocery grid layout.
    """

    def __init__(
        self,
        client: VlmClient,
        domain: str,
        detector: Detector | None = None,
        prompt_path: str | Path | None = None,
        structured: bool = True,
        reask: bool = True,
        tile_px: int = 224,
        max_crops_per_grid: int = 48,
        crop_pad: float = 0.05,
    ):
        from vlmgloc.perception.vlm.prompts import load_prompt, response_schema

        if domain not in tuple(Domain):
            raise VlmGlocError(f"unknown domain '{domain}' (choose {choices(Domain)})")
        if domain == Domain.GROCERY and detector is None:
            raise VlmGlocError("grocery images need a product detector (--detector-weights or --boxes-file)")
        self.client = client
        self.domain = domain
        self.detector = detector
        self.reask = reask
        self.template = load_prompt(domain, prompt_path)
        self.schema = response_schema(domain) if structured else None
        self.tile_px, self.max_crops_per_grid, self.crop_pad = tile_px, max_crops_per_grid, crop_pad

    def annotate(
        self, image: ImageInput, depth: NDArray[np.float64] | None = None, key: str | None = None
    ) -> ImageAnnotation:
        """Annotate one image (encoded bytes or a PIL image); ``depth`` in metres fills ``depth_m``.

        ``key`` names the image for a detector that looks boxes up by name (``BoxesFromFile``).
        """
        if self.domain == Domain.LAB:
            return self._lab(image, depth)
        return self._grocery(image, depth, key)

    def _meta(self, answer: Answer | None) -> dict[str, Any]:
        info: dict[str, Any] = {"backend": self.client.backend.name, "model": self.client.backend.model}
        if answer is not None and answer.response is not None:
            info.update(cached=answer.cached, latency_s=round(answer.response.latency_s, 3))
        return info

    def _failed(self, answer: Answer, reasked: bool) -> ImageAnnotation:
        info = self._meta(answer) | {"failure": answer.failure or "unparsable"}
        if reasked:
            info["reasked"] = True
        return ImageAnnotation(None, "failed", info)

    def _lab(self, image: Any, depth: NDArray[np.float64] | None) -> ImageAnnotation:
        from vlmgloc.perception.vlm.prompts import render_prompt

        answer, result, reasked = ask_parsed(
            self.client, [image], render_prompt(self.template), self.domain, self.schema, self.reask
        )
        if result is None or needs_reask(result):
            return self._failed(answer, reasked)
        info = self._meta(answer) | {"kept": result.kept, "dropped": result.dropped}
        return ImageAnnotation(with_depth(result.annotation, depth), "partial" if result.dropped else "ok", info)

    def _grocery(self, image: Any, depth: NDArray[np.float64] | None, key: str | None) -> ImageAnnotation:
        import io

        from PIL import Image

        from vlmgloc.perception.grid import compose_grids, normalize_crop_id
        from vlmgloc.perception.vlm.prompts import render_prompt

        if isinstance(image, (bytes, bytearray, memoryview)):
            with Image.open(io.BytesIO(bytes(image))) as opened:
                image = opened.convert("RGB")
        assert self.detector is not None  # __init__ refuses the grocery domain without one
        detections = self.detector.detect(image, key=key)
        if not detections:
            return ImageAnnotation(GroceryAnnotation((), suitable_for_localization=False), "ok", {"crops": 0})
        grids = compose_grids(
            image,
            [d.box for d in detections],
            tile_px=self.tile_px,
            max_per_grid=self.max_crops_per_grid,
            pad=self.crop_pad,
        )
        products: list[GroceryProduct] = []
        suitable, failures, last = False, [], None
        for grid in grids:
            answer, result, reasked = ask_parsed(
                self.client, [grid.image], render_prompt(self.template, n=grid.n), self.domain, self.schema, self.reask
            )
            last = answer
            if result is None or needs_reask(result):
                failures.append(answer)
                continue
            assert isinstance(result.annotation, GroceryAnnotation)
            suitable = suitable or result.annotation.suitable_for_localization
            cells = grid.cells_by_id()
            for product in result.annotation.products:
                cell = cells.get(normalize_crop_id(product.id))
                if cell is not None:
                    products.append(replace(product, id=f"C{cell.index}", box=cell.box))
        if len(failures) == len(grids):
            return self._failed(failures[0], False)
        annotation = GroceryAnnotation(tuple(products), suitable_for_localization=suitable and bool(products))
        info = self._meta(last) | {"crops": len(detections), "grids": len(grids), "kept": len(products)}
        return ImageAnnotation(with_depth(annotation, depth), "partial" if failures else "ok", info)
