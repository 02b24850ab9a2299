"""Monte Carlo localization: VLM-GLoc's hierarchical semantic filter and the AMCL / FCS-MCL baselines.

``make_localizer`` (also in ``vlmgloc.filter.vlm_gloc``) builds any of them; the observation and
estimate types live in ``vlmgloc.filter.types``. No heavy dependency (torch) is imported here.
"""

from vlmgloc.filter.types import Estimate, Localizer, SemanticObservation
from vlmgloc.filter.vlm_gloc import METHODS, make_localizer

__all__ = ["Estimate", "Localizer", "SemanticObservation", "METHODS", "make_localizer"]
