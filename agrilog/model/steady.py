"""The steady decision rule: a soft band on log scores, held by a hysteresis play.

The paper's rule takes its slopes from the standard deviations of the raw validation scores. A
Deep SVDD score is a squared distance: normal scores crowd near zero while anomalous ones spread
over orders of magnitude, so sigma_n is hundreds of times smaller than sigma_a and the band below
th shrinks to a step; frame-to-frame noise around th then flips delta back and forth.

This rule works on z = log(score) (or the raw score when validation scores are not all
positive, as for the scikit-learn baselines), where both classes have comparable spreads:

- each class is summarised robustly, by its median m and its scaled MAD (1.4826 MAD), so a few
  odd validation frames do not move the rule;
- the centre c lies between the medians, as many of its class's spreads from each:
  c = (m_n sigma_a + m_a sigma_n) / (sigma_n + sigma_a);
- s is a logistic of (u - c) / w, through 0.5 at c, with w = (c - m_n) / ln 49 below c and
  (m_a - c) / ln 49 above it, so that s = 0.02 at the normal median and 0.98 at the anomalous
  one: a real soft band between the classes, not a step;
- u is z passed through a play (backlash) of half-width h: u only moves when z leaves
  [u - h, u + h]. Noise smaller than 2h never moves u, so delta cannot flicker on it, while a
  real change of the score passes through whole. h is a quarter of the distance between the
  medians, and at most half the distance from c to either median.

s depends on the frames before it: `s` takes scores in time order. With `stateless=True` (or a
single frame) u = z, the logistic alone.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from agrilog.errors import EmptyResultError

STEADY = "steady"
PAPER = "paper"
RULE_KINDS = (STEADY, PAPER)
DEFAULT_RULE = STEADY
MAD_SCALE = 1.4826  # MAD to a normal distribution's standard deviation
BAND_EDGE = 49.0  # logistic odds at the band's edges: s = 0.02 and 0.98
PLAY_SHARE = 0.25  # play half-width, as a share of the distance between the medians
TINY = 1e-12


@dataclass(frozen=True)
class SteadyRule:
    """Log-score logistic with a hysteresis play; its statistics in the transformed space."""

    transform: str  # log or identity
    median_normal: float
    median_anomalous: float
    spread_normal: float
    spread_anomalous: float
    centre: float
    width_normal: float
    width_anomalous: float
    play: float

    def transformed(self, scores: np.ndarray) -> np.ndarray:
        """The transformed z of raw scores (log of scores floored at a tiny positive value, or identity)."""
        scores = np.asarray(scores, np.float64)
        if self.transform == "log":
            return np.log(np.maximum(scores, TINY))
        return scores

    def held(self, z: np.ndarray, start: float | None = None) -> np.ndarray:
        """u: z through the play of half-width h, in order; starts at z[0] (or `start`)."""
        return played(z, self.play, start)

    def s(self, scores: np.ndarray, *, stateless: bool = False) -> np.ndarray:
        """Normalised anomaly decision in [0, 1] of scores given in time order."""
        z = self.transformed(scores)
        u = z if stateless else self.held(z)
        width = np.where(u < self.centre, self.width_normal, self.width_anomalous)
        return 1.0 / (1.0 + np.exp(-(u - self.centre) / np.maximum(width, TINY)))

    def delta(self, scores: np.ndarray, *, stateless: bool = False) -> np.ndarray:
        """Confidence in the structure-based navigation: 1 - s."""
        return 1.0 - self.s(scores, stateless=stateless)

    def score_at(self, s: float) -> float:
        """The raw score at which the stateless s equals `s` (for plots and band widths)."""
        width = self.width_normal if s < 0.5 else self.width_anomalous
        z = self.centre + width * np.log(s / (1.0 - s))
        return float(np.exp(z)) if self.transform == "log" else float(z)

    @property
    def upper(self) -> float:
        """Raw score where the stateless s reaches 0.98."""
        return self.score_at(BAND_EDGE / (1.0 + BAND_EDGE))

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SteadyRule:
        """Inverse of `as_dict`."""
        return cls(**data)


def played(z: np.ndarray, half_width: float, start: float | None = None) -> np.ndarray:
    """The series z through a play (backlash), in order: u moves when z leaves [u - h, u + h].

    u starts at the first z that is a number (or `start`); a NaN z stays NaN, u unmoved.
    """
    out = np.array(z, np.float64)
    u = None if start is None else float(start)
    for i, value in enumerate(out):
        if math.isnan(value):
            continue
        u = value if u is None else min(max(u, value - half_width), value + half_width)
        out[i] = u
    return out


def _robust(values: np.ndarray) -> tuple[float, float]:
    median = float(np.median(values))
    return median, float(MAD_SCALE * np.median(np.abs(values - median)))


def fit_steady(scores: np.ndarray, anomalous: np.ndarray) -> SteadyRule:
    """The steady rule from validation scores and labels (True = anomalous).

    Without anomalous samples the anomalous side is taken as the normal side moved up by six
    normal spreads, so the rule still sits above nearly every normal score.
    """
    scores = np.asarray(scores, np.float64)
    anomalous = np.asarray(anomalous, bool)
    if not (~anomalous).any():
        raise EmptyResultError("no normal validation sample to calibrate the decision rule on")
    transform = "log" if (scores > 0).all() else "identity"
    z = np.log(scores) if transform == "log" else scores
    m_n, s_n = _robust(z[~anomalous])
    if anomalous.any():
        m_a, s_a = _robust(z[anomalous])
    else:
        m_a, s_a = m_n + 6.0 * max(s_n, TINY), s_n
    floor = 1e-6 * max(1.0, abs(m_n), abs(m_a))
    s_n, s_a = max(s_n, floor), max(s_a, floor)
    gap = m_a - m_n
    if gap <= floor:
        # The classes do not separate (a useless model): a narrow band at the pooled median.
        centre, width = float(np.median(z)), max(s_n, s_a)
        return SteadyRule(transform, m_n, m_a, s_n, s_a, centre, width, width, 0.0)
    centre = (m_n * s_a + m_a * s_n) / (s_n + s_a)
    below, above = centre - m_n, m_a - centre
    play = min(PLAY_SHARE * gap, 0.5 * below, 0.5 * above)
    return SteadyRule(
        transform,
        m_n,
        m_a,
        s_n,
        s_a,
        float(centre),
        float(below / np.log(BAND_EDGE)),
        float(above / np.log(BAND_EDGE)),
        float(play),
    )
