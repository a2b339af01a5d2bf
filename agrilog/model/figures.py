"""Training figures for people.

Loss and validation AUC per epoch (the paper's Fig. 9); the validation score distributions with
the decision rule drawn over them (Fig. 8).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from agrilog.model.rule import DecisionRule

if TYPE_CHECKING:
    from agrilog.model.history import EpochStats

NORMAL_COLOUR, ANOMALOUS_COLOUR = "#2c7bb6", "#d7191c"


def write_training_plot(path: Path, history: list[EpochStats], chosen_epoch: int | None) -> None:
    """Training loss (log scale) and validation ROC-AUC against the epoch."""
    epochs = [h.epoch for h in history]
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    loss_ax, auc_ax = fig.subplots(1, 2)
    loss_ax.plot(epochs, [h.loss for h in history], color="k", marker=".")
    loss_ax.set_yscale("log")
    loss_ax.set_xlabel("epoch")
    loss_ax.set_ylabel("Deep SVDD loss (train)")
    loss_ax.set_title("training loss")
    aucs = [np.nan if h.val_auc is None else h.val_auc for h in history]
    auc_ax.plot(epochs, aucs, color=ANOMALOUS_COLOUR, marker="o", ms=4, clip_on=False)
    if chosen_epoch is not None:
        for ax in (loss_ax, auc_ax):
            ax.axvline(
                chosen_epoch, color="0.5", ls="--", lw=1, label=f"kept: epoch {chosen_epoch}"
            )
        auc_ax.legend(loc="lower right", fontsize=8)
    auc_ax.set_xlabel("epoch")
    auc_ax.set_ylabel("ROC-AUC")
    auc_ax.set_title("validation ROC-AUC (U-turn vs in-row)")
    # A margin above 1.0, so that the usual AUC of 1 is a line of dots, not the plot's frame.
    auc_ax.set_ylim(min(0.5, np.nanmin(aucs) if np.isfinite(aucs).any() else 0.5), 1.02)
    for ax in (loss_ax, auc_ax):
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)  # epochs, not 1.2 or 1.4
    fig.savefig(path, dpi=100)


def write_score_plot(
    path: Path,
    scores: np.ndarray,
    anomalous: np.ndarray,
    rule: DecisionRule,
    method: str,
    *,
    scored: str = "Validation",
    auc: float | None = None,
) -> None:
    """Histograms of normal and anomalous scores, th, and s(score) over them.

    `scored` names the frames (train: the validation split; calibrate: the calibration rows),
    `auc` their ROC-AUC (the rule's validation AUC where not given).
    """
    fig = Figure(figsize=(8, 4.8), layout="constrained")
    ax = fig.subplots()
    finite = scores[np.isfinite(scores)]
    lo = min(float(finite.min()) if finite.size else rule.lower, rule.lower)
    hi = max(float(np.percentile(finite, 99.5)) if finite.size else rule.upper, rule.upper)
    bins = np.linspace(lo, hi + 1e-12, 60)
    for mask, colour, name in (
        (~anomalous, NORMAL_COLOUR, "normal (in-row)"),
        (anomalous, ANOMALOUS_COLOUR, "anomalous (U-turn)"),
    ):
        if mask.any():
            ax.hist(
                scores[mask],
                bins=bins,
                color=colour,
                alpha=0.55,
                density=True,
                label=f"{name}, n={int(mask.sum())}",
            )
    ax.axvline(
        rule.threshold, color="k", lw=1.5, label=f"th = {rule.threshold:.4g} ({rule.criterion})"
    )
    ax.set_xlabel(f"raw anomaly score ({method})")
    ax.set_ylabel("density")
    rule_ax = ax.twinx()
    grid = np.linspace(lo, hi, 400)
    rule_ax.plot(grid, rule.s(grid), color="0.2", ls="--", label="s(score), paper's rule")
    if rule.steady is not None:
        rule_ax.plot(
            grid,
            rule.steady.s(grid, stateless=True),
            color="#1b7837",
            ls="-.",
            label="s(score), steady rule (before its play)",
        )
    rule_ax.set_ylim(-0.02, 1.02)
    rule_ax.set_ylabel("s (delta = 1 - s)")
    handles = ax.get_legend_handles_labels()
    more = rule_ax.get_legend_handles_labels()
    # Below the plot, where it hides no bar and no curve.
    fig.legend(
        handles[0] + more[0],
        handles[1] + more[1],
        loc="outside lower center",
        ncols=3,
        fontsize=8,
        frameon=False,
    )
    auc = rule.validation_auc if auc is None else auc
    shown = "" if auc is None else f", ROC-AUC {auc:.3f}"
    ax.set_title(f"{scored} scores and the soft decision rule{shown}")
    fig.savefig(path, dpi=100)
