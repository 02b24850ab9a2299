"""Fixtures shared by the perception tests (the VLM back-end fixtures live in ``vlm/conftest.py``)."""

from tests.perception.vlm.conftest import dead_url, gemini_key

__all__ = ["dead_url", "gemini_key"]
