"""The semantic map as a page to look at: ``vlmgloc show-map DIR --out map.html``.

One self-contained HTML file (plotly, with plotly.js inlined: no server, no network): the occupancy
map as the background image, every landmark as a marker coloured by permanence (grocery products,
which have none, by category; hover: label, permanence, class, sightings, label variants) and every
pose-grid point of the semantic map as a small square (hover: the items visible from there and the
headings they are seen at; colour: how many items).
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import MissingDependencyError, VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.viz.drawing import PERMANENCE_COLORS, PERMANENCE_NAMES, occupancy_rgba

__all__ = ["cell_hover_texts", "map_figure", "write_map_page"]


def _direction_spans(bins: Sequence[int], n_bins: int) -> str:
    """Heading bins as compact circular degree ranges: ``"all round"``, ``"90°"``, ``"345°–30°, 180°"``."""
    if len(bins) >= n_bins:
        return "all round"
    step = 360.0 / n_bins
    present = np.zeros(n_bins, dtype=bool)
    present[list(bins)] = True
    starts = [b for b in range(n_bins) if present[b] and not present[b - 1]]
    spans = []
    for first in starts:
        last = first
        while present[(last + 1) % n_bins] and (last + 1) % n_bins != first:
            last = (last + 1) % n_bins
        a, b = (first * step) % 360.0, (last * step) % 360.0
        spans.append(f"{a:.0f}°" if first == last else f"{a:.0f}°–{b:.0f}°")
    return ", ".join(spans)


def cell_hover_texts(
    xy: NDArray[np.float64],
    headings: NDArray[np.float64],
    strings: Sequence[str],
    string_index: NDArray[np.int32],
    max_items: int = 40,
) -> tuple[list[str], NDArray[np.int64]]:
    """Hover text and number of distinct visible items of each xy point of a semantic map's pose grid.

    ``string_index`` is (K * B,) in the map's cell order (``xy * B + heading``, heading bin ``h`` at
    ``h * 360° / B``). The text lists each item seen from the point (in any heading) with the headings
    it is seen at (0° = +x, 90° = +y), at most ``max_items`` of them.
    """
    from vlmgloc.perception.scene import ITEM_SEPARATOR

    k, b = len(xy), len(headings)
    table = np.asarray(string_index).reshape(k, b)
    split = [tuple(s.split(ITEM_SEPARATOR)) if s else () for s in strings]
    texts: list[str] = []
    counts = np.zeros(k, dtype=np.int64)
    for i in range(k):
        seen: dict[str, list[int]] = {}
        for j in range(b):
            for item in split[int(table[i, j])]:
                seen.setdefault(item, []).append(j)
        counts[i] = len(seen)
        lines = [f"<b>x {xy[i, 0]:.2f}, y {xy[i, 1]:.2f}</b>: {len(seen)} items visible (heading 0° = +x, 90° = +y)"]
        for item in sorted(seen)[:max_items]:
            lines.append(f"{html.escape(item)} <i>({_direction_spans(seen[item], b)})</i>")
        if len(seen) > max_items:
            lines.append(f"… and {len(seen) - max_items} more")
        if not seen:
            lines.append("nothing")
        texts.append("<br>".join(lines))
    return texts, counts


def _map_image_uri(occupancy_map: OccupancyMap) -> str:
    from PIL import Image

    rgba = occupancy_rgba(occupancy_map)[::-1]  # image row 0 is the top (highest y)
    buffer = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(buffer, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def map_figure(occupancy_map: OccupancyMap, semantic_map: Any, title: str = "") -> Any:
    """The plotly figure: map image, pose-grid points with what is visible, landmarks by permanence."""
    try:
        import plotly.graph_objects as go
    except ImportError:
        raise MissingDependencyError.for_extra("plotly", "viz") from None
    ox, oy, _ = occupancy_map.origin
    w, h = occupancy_map.size_m
    fig = go.Figure()
    grid = semantic_map.grid
    xy = grid.xy
    texts, counts = cell_hover_texts(xy, grid.headings, semantic_map.strings, semantic_map.string_index)
    if len(xy):
        fig.add_trace(
            go.Scatter(
                x=xy[:, 0],
                y=xy[:, 1],
                mode="markers",
                name="pose grid (hover: what is visible)",
                marker=dict(
                    symbol="square",
                    size=5,
                    color=counts,
                    colorscale="Viridis",
                    opacity=0.55,
                    colorbar=dict(title="items visible<br>(any heading)", x=1.0, len=0.6, y=0.3),
                ),
                hovertext=texts,
                hoverinfo="text",
            )
        )
    # lab landmarks are grouped (and coloured) by permanence; grocery products, which have none, by category
    by_permanence = any(lm.perm is not None for lm in semantic_map.landmarks)
    groups: dict[str, list[Any]] = {}
    for lm in semantic_map.landmarks:
        key = PERMANENCE_NAMES.get(lm.perm, str(lm.perm)) if by_permanence else (lm.cls or "other")
        groups.setdefault(key, []).append(lm)
    for name, group in sorted(groups.items()):
        hover = []
        for lm in group:
            variants = ", ".join(lm.variants[:5]) + (" …" if len(lm.variants) > 5 else "")
            hover.append(
                "<br>".join(
                    line
                    for line in [
                        f"<b>{html.escape(lm.label)}</b>",
                        f"permanence: {PERMANENCE_NAMES.get(lm.perm, str(lm.perm))}"
                        + (f" ({lm.perm})" if lm.perm else ""),
                        f"class: {html.escape(lm.cls or '-')}",
                        f"sightings: {lm.n_observations}",
                        f"at x {lm.x:.2f}, y {lm.y:.2f}",
                        f"also called: {html.escape(variants)}" if len(lm.variants) > 1 else "",
                    ]
                    if line
                )
            )
        marker = dict(size=10, line=dict(color="black", width=1), symbol="circle")
        if by_permanence:
            marker["color"] = PERMANENCE_COLORS.get(group[0].perm, PERMANENCE_COLORS[None])
        fig.add_trace(
            go.Scatter(
                x=[lm.x for lm in group],
                y=[lm.y for lm in group],
                mode="markers",
                name=f"landmarks: {html.escape(name)} ({len(group)})",
                marker=marker,
                hovertext=hover,
                hoverinfo="text",
            )
        )
    fig.add_layout_image(
        dict(
            source=_map_image_uri(occupancy_map),
            xref="x",
            yref="y",
            x=ox,
            y=oy + h,
            sizex=w,
            sizey=h,
            sizing="stretch",
            layer="below",
            opacity=1.0,
        )
    )
    heading = title or "semantic map"
    fig.update_layout(
        title=dict(
            text=f"{html.escape(heading)} — {len(semantic_map.landmarks)} landmarks, {len(xy)} grid points, "
            f"{grid.heading_bins} headings, {len(semantic_map.strings)} distinct scenes"
        ),
        xaxis=dict(title="x (m)", range=[ox, ox + w], showgrid=False, zeroline=False, constrain="domain"),
        yaxis=dict(title="y (m)", range=[oy, oy + h], showgrid=False, zeroline=False, scaleanchor="x", scaleratio=1),
        plot_bgcolor="white",
        hoverlabel=dict(align="left", font=dict(family="monospace", size=11)),
        legend=dict(orientation="h", y=-0.12),
        margin=dict(l=60, r=40, t=60, b=40),
        height=800,
    )
    return fig


def write_map_page(occupancy_map: OccupancyMap, semantic_map: Any, out: str | Path, title: str = "") -> Path:
    """Write the self-contained page (plotly.js inlined) atomically; returns its path."""
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise VisualizationError("the map page must end in .html", path=out)
    if semantic_map.map_hash is not None and semantic_map.map_hash != occupancy_map.content_hash:
        raise VisualizationError(
            f"the semantic map was built for occupancy map {semantic_map.map_hash}, not this "
            f"one ({occupancy_map.content_hash}): pass the map it was built on"
        )
    fig = map_figure(occupancy_map, semantic_map, title)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    fig.write_html(tmp, include_plotlyjs=True, full_html=True, config={"scrollZoom": True, "displaylogo": False})
    tmp.replace(out)
    return out
