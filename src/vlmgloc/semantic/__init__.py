"""vlmgloc.semantic: the offline semantic map (landmarks, visibility, scene strings, embeddings, retrieval).

Import the submodules directly (``vlmgloc.semantic.semantic_map``, ``vlmgloc.semantic.encoder``, ...);
nothing heavy (torch, sentence-transformers, faiss) is imported here.
"""

from vlmgloc.semantic.encoder import HashingEncoder, TextEncoder, load_encoder
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = ["HashingEncoder", "TextEncoder", "load_encoder", "Landmark", "PoseGrid", "SemanticMap"]
