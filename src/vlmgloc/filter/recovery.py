"""Recovery from a wrong mode (beyond the paper; ``config.recovery``, off in the paper presets).

* :class:`SemanticRecoveryMonitor` (VLM-GLoc): at every semantic update *while there is an
  estimate* (a wrong mode can only be left once one has been chosen) the localizer reports two
  health signals of the estimate's mode (the particles within ``dbscan_eps`` and pi/4 of it): the
  *semantic gap* ``max_cells cos(e_t, e_i) - max_mode cos(e_t, E_M(x_n))`` (how much better some map
  cell explains the query than the best hypothesis of the mode) and the *range health*
  ``max_mode L_range(z_t | x_n) / B`` (the best per-beam range log likelihood in the mode). When the
  *median* gap of the last ``window`` updates exceeds ``semantic_drop``, or the median range health
  falls below ``range_threshold`` (either signal suffices), it asks for an
  injection, at most once per ``cooldown`` frames. Medians, not means: one odd VLM description or
  one cluttered scan must not trigger it; a majority of the window must.
* :class:`AugmentedMclMonitor` (AMCL): Probabilistic Robotics Table 8.3. Short- and long-term averages
  ``w_fast``, ``w_slow`` of the mean measurement likelihood; at resampling each particle is replaced
  by a uniform one with probability ``max(0, 1 - w_fast / w_slow)``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from vlmgloc.config import RecoveryConfig

__all__ = ["SemanticRecoveryMonitor", "AugmentedMclMonitor"]


class SemanticRecoveryMonitor:
    """Watches semantic gap and range health; says when to re-inject particles."""

    def __init__(self, config: RecoveryConfig):
        self.config = config
        self._gaps: deque[float] = deque(maxlen=config.window)
        self._range: deque[float] = deque(maxlen=config.window)
        self._last_recovery: int | None = None

    def observe(self, semantic_gap: float | None, range_health: float | None) -> None:
        """Record one semantic update (either signal may be missing)."""
        if semantic_gap is not None:
            self._gaps.append(float(semantic_gap))
        if range_health is not None:
            self._range.append(float(range_health))

    @property
    def semantic_low(self) -> bool:
        full = len(self._gaps) == self._gaps.maxlen
        return full and float(np.median(self._gaps)) > self.config.semantic_drop

    @property
    def range_low(self) -> bool:
        full = len(self._range) == self._range.maxlen
        return full and float(np.median(self._range)) < self.config.range_threshold

    def should_recover(self, frame: int) -> bool:
        """True when recovery is enabled, the signals say so and the cooldown has passed."""
        if not self.config.enabled:
            return False
        if self._last_recovery is not None and frame - self._last_recovery < self.config.cooldown:
            return False
        return self.semantic_low or self.range_low

    def recovered(self, frame: int) -> None:
        """Note an injection: the windows restart so the new particles get a fair hearing."""
        self._last_recovery = frame
        self._gaps.clear()
        self._range.clear()


class AugmentedMclMonitor:
    """``w_slow`` / ``w_fast`` averages of the mean measurement likelihood (Table 8.3)."""

    def __init__(self, config: RecoveryConfig):
        self.config = config
        self.w_slow = 0.0
        self.w_fast = 0.0

    def observe(self, mean_likelihood: float) -> None:
        if not np.isfinite(mean_likelihood) or mean_likelihood <= 0.0:
            return
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = float(mean_likelihood)
            return
        self.w_slow += self.config.alpha_slow * (mean_likelihood - self.w_slow)
        self.w_fast += self.config.alpha_fast * (mean_likelihood - self.w_fast)

    @property
    def injection_probability(self) -> float:
        if not self.config.enabled or self.w_slow <= 0.0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)
