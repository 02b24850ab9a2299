"""Routes over the waypoint graph and their ground-truth poses in time.

* :func:`euler_tour` is the mapping traversal: every graph edge once in each direction (an Euler
  circuit of the doubled graph always exists), so every aisle and corridor is seen both ways.
* :func:`random_route` is a test traversal: a random walk that avoids turning back.
* :func:`route_keyframes` turns a route into timed keyframes (turn in place at the turn rate, walk
  at a jittered speed, pause, look around); :func:`sample_poses` samples them at the frame rate and
  adds the handheld pan (smooth sinusoids) and gait/hand shake.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import ConfigError
from vlmgloc.geometry import wrap_angle
from vlmgloc.sim.config import MotionProfile

__all__ = ["adjacency", "euler_tour", "random_route", "jitter_route", "route_keyframes", "sample_poses"]


def adjacency(n_nodes: int, edges: list[tuple[int, int]]) -> list[list[int]]:
    """Neighbour lists (sorted, so results never depend on edge order)."""
    nbrs: list[set[int]] = [set() for _ in range(n_nodes)]
    for a, b in edges:
        nbrs[a].add(b)
        nbrs[b].add(a)
    return [sorted(n) for n in nbrs]


def euler_tour(n_nodes: int, edges: list[tuple[int, int]], start: int, rng: np.random.Generator) -> list[int]:
    """Node sequence traversing every edge once in each direction (Hierholzer, random neighbour order)."""
    nbrs = adjacency(n_nodes, edges)
    if not nbrs[start]:
        raise ConfigError(f"waypoint {start} has no edges")
    remaining = {u: [nbrs[u][int(i)] for i in rng.permutation(len(nbrs[u]))] for u in range(n_nodes)}
    stack, tour = [start], []
    while stack:
        u = stack[-1]
        if remaining[u]:
            stack.append(remaining[u].pop())
        else:
            tour.append(stack.pop())
    return tour[::-1]


def random_route(
    nodes: NDArray[np.float64], edges: list[tuple[int, int]], start: int, length_m: float, rng: np.random.Generator
) -> list[int]:
    """A random walk from ``start`` at least ``length_m`` long that only turns back at dead ends."""
    nbrs = adjacency(len(nodes), edges)
    route, travelled = [start], 0.0
    while travelled < length_m:
        here = route[-1]
        options = [n for n in nbrs[here] if len(route) < 2 or n != route[-2]] or nbrs[here]
        nxt = options[int(rng.integers(len(options)))]
        travelled += float(np.linalg.norm(nodes[nxt] - nodes[here]))
        route.append(nxt)
    return route


def jitter_route(
    points: NDArray[np.float64],
    sigma: float,
    clearance: float,
    distance_at: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Move waypoints off the centreline by up to ``2 sigma`` where the free space allows it."""
    out = points.copy()
    if sigma <= 0 or len(points) == 0:
        return out
    offsets = np.clip(rng.normal(0.0, sigma, size=points.shape), -2 * sigma, 2 * sigma)
    candidate = points + offsets
    ok = distance_at(candidate) >= clearance
    out[ok] = candidate[ok]

    def segment_ok(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        n = max(2, int(np.linalg.norm(b - a) / 0.05) + 1)
        pts = a[None, :] + np.linspace(0, 1, n)[:, None] * (b - a)[None, :]
        return bool(np.all(distance_at(pts) >= min(clearance, 0.2)))

    for _ in range(len(points)):
        bad = [i for i in range(len(out) - 1) if not segment_ok(out[i], out[i + 1])]
        if not bad:
            break
        for i in bad:
            out[i], out[i + 1] = points[i], points[i + 1]
    return out


def route_keyframes(
    points: NDArray[np.float64],
    profile: MotionProfile,
    rng: np.random.Generator,
    look: NDArray[np.bool_] | None = None,
    look_angle: float = math.pi / 2,
    look_once: bool = False,
) -> NDArray[np.float64]:
    """Timed keyframes ``(K, 4)``: ``t, x, y, theta`` with theta unwrapped (so it interpolates linearly).

    At each interior waypoint the platform may pause and may look around (turn ``look_angle`` to one
    side, then to the other, then on; with ``look_once`` only on a waypoint's first visit, where
    ``points`` repeat exactly); it turns in place towards the next segment at the turn rate and walks
    it at the nominal speed times a per-segment jitter.
    """
    if len(points) < 2:
        raise ConfigError("a route needs at least two waypoints")
    look = np.zeros(len(points), dtype=bool) if look is None else look
    d0 = points[1] - points[0]
    heading = math.atan2(d0[1], d0[0])
    t = 0.0
    frames = [(t, points[0, 0], points[0, 1], heading)]

    def turn_to(target: float) -> None:
        nonlocal t, heading
        delta = math.remainder(target - heading, 2.0 * math.pi)
        if abs(delta) < 1e-9:
            return
        t += abs(delta) / profile.turn_rate_rps
        heading += delta
        frames.append((t, frames[-1][1], frames[-1][2], heading))

    def wait(duration: float) -> None:
        nonlocal t
        t += duration
        frames.append((t, frames[-1][1], frames[-1][2], heading))

    looked: set[tuple[float, float]] = set()
    for i in range(len(points) - 1):
        if i > 0:
            if rng.random() < profile.stop_probability:
                wait(float(rng.uniform(*profile.stop_duration_s)))
            key = (round(float(points[i, 0]), 1), round(float(points[i, 1]), 1))
            if look[i] and not (look_once and key in looked) and rng.random() < profile.look_around_probability:
                looked.add(key)
                first = 1.0 if rng.random() < 0.5 else -1.0
                base = heading
                turn_to(base + first * look_angle)
                wait(0.4)
                turn_to(base)
                turn_to(base - first * look_angle)
                wait(0.4)
        seg = points[i + 1] - points[i]
        length = float(np.hypot(*seg))
        if length < 1e-6:
            continue
        turn_to(math.atan2(seg[1], seg[0]))
        speed = profile.speed_mps * float(np.clip(1.0 + profile.speed_jitter * rng.standard_normal(), 0.5, 1.5))
        t += length / speed
        frames.append((t, points[i + 1, 0], points[i + 1, 1], heading))
    return np.asarray(frames, dtype=np.float64)


def sample_poses(
    keyframes: NDArray[np.float64], times: NDArray[np.float64], profile: MotionProfile, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Poses ``(T, 3)`` at ``times`` and the camera's smooth turn rate ``(T,)`` (rad/s).

    The keyframes are interpolated; a handheld camera adds a smooth pan (three sinusoids with random
    periods in ``pan_period_s`` and phases, scaled to a std of ``pan_amplitude_deg``), and every
    platform a white heading shake (``heading_wobble_deg``, too fast to blur, left out of the rate).
    """
    kt = keyframes[:, 0]
    x = np.interp(times, kt, keyframes[:, 1])
    y = np.interp(times, kt, keyframes[:, 2])
    theta = np.interp(times, kt, keyframes[:, 3])
    n = len(times)
    if profile.pan_amplitude_deg > 0 and n > 0:
        periods = rng.uniform(*profile.pan_period_s, size=3)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=3)
        weights = rng.dirichlet(np.ones(3))
        amplitude = math.radians(profile.pan_amplitude_deg) * np.sqrt(2.0 * weights)
        theta = theta + (amplitude[None, :] * np.sin(2 * np.pi * times[:, None] / periods[None, :] + phases)).sum(1)
    rate = np.zeros(n)
    if n > 1:
        rate[1:] = np.abs(np.diff(theta)) / np.maximum(np.diff(times), 1e-6)
        rate[0] = rate[1]
    if profile.heading_wobble_deg > 0:
        theta = theta + rng.normal(0.0, math.radians(profile.heading_wobble_deg), size=n)
    return np.column_stack([x, y, wrap_angle(theta)]), rate
