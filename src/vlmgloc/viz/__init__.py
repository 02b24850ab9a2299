"""Seeing a localizer work: the Foxglove live view and MCAP recording, per-frame particle recordings,
animated replays (GIF/MP4) and the semantic map as an interactive HTML page.

Plotting, foxglove-sdk and plotly are imported inside the functions that use them (the ``viz`` extra).
"""

__all__: list[str] = []
