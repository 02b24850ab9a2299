"""vlmgloc.eval: the paper's evaluation (Section 5, Appendix E), its tables and figures, and the demo.

Submodules: ``metrics`` (pure numpy), ``runner`` (resumable parallel scheduling), ``ablations``
(named variants), ``observations`` (query cache), ``experiment`` (one dataset end to end),
``report`` (results.json + report.md), ``plots`` (matplotlib, lazy), ``demo``. Import them directly;
nothing heavy is imported here.
"""

__all__: list[str] = []
