"""Monte Carlo localization: VLM-GLoc's hierarchical semantic filter and the AMCL / FCS-MCL baselines.

Import the localizers from ``vlmgloc.filter.localizer`` (``make_localizer``); the observation and
estimate types also live in ``vlmgloc.filter.types``. No heavy dependency is imported here.
"""

from vlmgloc.filter.types import Estimate, Localizer, SemanticObservation

__all__ = ["Estimate", "Localizer", "SemanticObservation"]
