"""vlmgloc: semantic global localization with VLM scene descriptions and Monte Carlo localization.

The core import is light (numpy, scipy, pydantic); torch, sentence-transformers and the VLM
SDKs are imported only by the modules that need them.
"""

from vlmgloc.errors import VlmGlocError

__version__ = "0.1.0"

__all__ = ["VlmGlocError", "__version__"]
