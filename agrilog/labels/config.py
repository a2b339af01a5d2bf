"""The labelling rule: the row-end shift, whose position counts, and the row-end treatments.

Its own module because datasets, models and summaries all read it back from their manifests.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from dataclasses import fields as setting_fields
from typing import Any, Literal

from agrilog.errors import ConfigError

# The row-end treatments of a manifest that names none: the paper's rule, what it was made with.
UNNAMED_ROW_ENDS = {"headland_margin_m": 0.0, "sight_share": 0.0}


@dataclass(frozen=True)
class LabelConfig:
    """The labelling rule and the split's seed."""

    shift_m: float = 5.0
    position: Literal["sensor", "base"] = "sensor"
    heading_gate_deg: float = 20.0
    headland_margin_m: float = 0.0
    # > 0: headland frames whose region of interest sees this share of rows are transition.
    # 0 is the paper's rule; 0.5 took the validation ROC-AUC of 4 sensors x 3 field kinds from
    # 0.972-0.999 to 0.999-1.000 (docs/benchmarks.md, labels near row ends).
    sight_share: float = 0.5
    seed: int = 0

    def check(self) -> None:
        """Refuse values that make no labels."""
        if self.shift_m < 0:
            raise ConfigError(f"--shift {self.shift_m}: must be 0 or more")
        if self.position not in ("sensor", "base"):
            raise ConfigError(f"--position {self.position!r}: expected sensor or base")
        if self.headland_margin_m < 0:
            raise ConfigError(f"--headland-margin {self.headland_margin_m}: must be 0 or more")
        if not 0 <= self.sight_share <= 1:
            raise ConfigError(f"--sight-share {self.sight_share}: expected a share in [0, 1]")
        if not 0 < self.heading_gate_deg <= 90:
            raise ConfigError(f"--heading-gate {self.heading_gate_deg}: expected (0, 90] degrees")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> LabelConfig:
        """The config a manifest recorded (dataset.json's `config`, model.json's `labels`).

        Settings it does not name keep the defaults, but for the row-end treatments: a manifest
        that names none predates them, so it was labelled with the paper's rule. Keys that are
        not settings (a manifest written by another program may add its own) are ignored.
        """
        known = {f.name for f in setting_fields(cls)}
        named = {k: v for k, v in values.items() if k in known}
        config = cls(**{**UNNAMED_ROW_ENDS, **named})
        config.check()
        return config

    def with_shift(self, shift_m: float) -> LabelConfig:
        """The same rule with another shift, checked."""
        config = replace(self, shift_m=float(shift_m))
        config.check()
        return config
