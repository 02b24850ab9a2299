"""Fixtures shared by the perception tests (the VLM back-end fixtures live in ``vlm/conftest.py``)."""

from tests.perception.vlm.conftest import gemini_key

__all__ = ["gemini_key"]
