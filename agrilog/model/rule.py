"""The soft decision rule (Nehme et al., Sec. III-B.5): raw score to s in [0, 1], delta = 1 - s.

th is the threshold of the validation ROC curve that maximises Youden's J = TPR - FPR (anomalous
is positive, higher scores more anomalous). sigma_n and sigma_a are the standard deviations of
the raw validation scores of normal and anomalous samples. s rises through 0.5 at th with slope
1/sigma_n below it and 1/sigma_a above it, saturating at th - 0.5 sigma_n (s = 0) and
th + 0.5 sigma_a (s = 1). delta = 1 - s is the confidence given to the LiDAR row tracking.

The model also carries the steady rule (`agrilog.model.steady`), and `kind` says which of the two
scoring uses by default; a model.json written before the steady rule has neither, and loads as
the paper's rule.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from agrilog.errors import ConfigError, EmptyResultError
from agrilog.model.steady import DEFAULT_RULE, PAPER, RULE_KINDS, STEADY, SteadyRule, fit_steady

TINY = 1e-12


@dataclass(frozen=True)
class DecisionRule:
    """th, sigma_n, sigma_a and how they were found."""

    threshold: float
    sigma_normal: float
    sigma_anomalous: float
    criterion: str = "youden"
    validation_auc: float | None = None
    calibrated_on: dict[str, int] | None = None  # sample counts per label
    kind: str = PAPER  # the rule scoring uses unless told: paper or steady
    steady: SteadyRule | None = None
    calibration: dict[str, Any] | None = None  # set by `agrilog calibrate`: where it came from

    @property
    def lower(self) -> float:
        """Score below which s = 0 (full confidence in the LiDAR)."""
        return self.threshold - 0.5 * self.sigma_normal

    @property
    def upper(self) -> float:
        """Score above which s = 1 (no confidence)."""
        return self.threshold + 0.5 * self.sigma_anomalous

    def s(self, scores: np.ndarray) -> np.ndarray:
        """The normalised anomaly decision, in [0, 1], of each raw score."""
        scores = np.asarray(scores, np.float64)
        below = 0.5 + (scores - self.threshold) / max(self.sigma_normal, TINY)
        above = 0.5 + (scores - self.threshold) / max(self.sigma_anomalous, TINY)
        return np.clip(np.where(scores < self.threshold, below, above), 0.0, 1.0)

    def delta(self, scores: np.ndarray) -> np.ndarray:
        """Confidence in the structure-based navigation: 1 - s."""
        return 1.0 - self.s(scores)

    def kind_of(self, kind: str | None) -> str:
        """The rule asked for (None: the model's default), refused when the model lacks it."""
        kind = self.kind if kind is None else kind
        if kind not in RULE_KINDS:
            raise ConfigError(f"--rule {kind!r}: expected {' or '.join(RULE_KINDS)}")
        if kind == STEADY and self.steady is None:
            raise ConfigError(
                "--rule steady: this model.json has only the paper's rule (trained before the "
                "steady rule): use --rule paper, or `agrilog calibrate` it"
            )
        return kind

    def s_of(self, scores: np.ndarray, kind: str | None = None) -> np.ndarray:
        """The anomaly decision s of scores in time order by the named rule (None: the model's default)."""
        if self.kind_of(kind) == STEADY:
            assert self.steady is not None
            return self.steady.s(scores)
        return self.s(scores)

    def upper_of(self, kind: str | None = None) -> float:
        """The score at which the named rule is (nearly) sure of an anomaly, for plots."""
        if self.kind_of(kind) == STEADY:
            assert self.steady is not None
            return self.steady.upper
        return self.upper

    def available(self) -> list[str]:
        """The rules this model can apply, its default first."""
        kinds = [PAPER] if self.steady is None else [STEADY, PAPER]
        return sorted(kinds, key=lambda k: k != self.kind)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        out = asdict(self)
        for optional in ("steady", "calibration"):
            if out[optional] is None:
                out.pop(optional)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DecisionRule:
        """Inverse of `as_dict`; a dict without kind is the paper's rule alone."""
        data = dict(data)
        steady = data.pop("steady", None)
        return cls(**data, steady=None if steady is None else SteadyRule.from_dict(steady))


def calibrate(
    scores: np.ndarray, anomalous: np.ndarray, kind: str = DEFAULT_RULE
) -> tuple[DecisionRule, list[str]]:
    """Both rules from validation scores and their labels (True = anomalous), with warnings.

    `kind` names the one scoring uses by default.

    Without anomalous validation samples there is no ROC curve: th falls back to the 99th
    percentile of the normal scores and sigma_a to sigma_n, and a warning says so.
    """
    from sklearn.metrics import roc_auc_score, roc_curve  # scikit-learn: seconds to import

    scores = np.asarray(scores, np.float64)
    anomalous = np.asarray(anomalous, bool)
    normal_scores, anomalous_scores = scores[~anomalous], scores[anomalous]
    if normal_scores.size == 0:
        raise EmptyResultError("no normal validation sample to calibrate the decision rule on")
    counts = {"normal": int(normal_scores.size), "anomalous": int(anomalous_scores.size)}
    sigma_n = float(np.std(normal_scores))
    warnings = []
    if anomalous_scores.size == 0:
        warnings.append(
            "the validation split has no anomalous sample: th is the 99th percentile of the "
            "normal scores and sigma_a = sigma_n, so the rule is not checked against U-turns"
        )
        rule = DecisionRule(
            float(np.percentile(normal_scores, 99)),
            sigma_n,
            sigma_n,
            criterion="normal-p99",
            calibrated_on=counts,
            kind=kind,
            steady=fit_steady(scores, anomalous),
        )
        return rule, warnings
    fpr, tpr, thresholds = roc_curve(anomalous, scores)
    best = int(np.argmax(tpr - fpr))
    threshold = float(thresholds[best])
    if not np.isfinite(threshold):  # roc_curve's first threshold is +inf
        threshold = float(np.max(scores))
    rule = DecisionRule(
        threshold,
        sigma_n,
        float(np.std(anomalous_scores)),
        criterion="youden",
        validation_auc=float(roc_auc_score(anomalous, scores)),
        calibrated_on=counts,
        kind=kind,
        steady=fit_steady(scores, anomalous),
    )
    return rule, warnings
