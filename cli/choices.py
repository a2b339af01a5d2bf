"""The values of every option that is a choice, so that help lists them and click checks them.

They are spelled here, not imported, because the library modules that own them pull in torch,
numba or the log writers, and a command must parse without those; tests/test_cli_startup.py
checks that each list equals the library's own.
"""

from __future__ import annotations

from typing import Literal

Vineyard = Literal["narrow", "wide", "orchard"]
LogFormat = Literal["mcap", "mcap-ros1", "ros1", "rosbag2"]
Storage = Literal["sqlite3", "mcap"]
Layout = Literal["ouster", "velodyne", "hesai", "compact"]
ConditionRows = Literal["test", "all"]
GnssDriver = Literal["ublox", "septentrio", "nmea"]
Sensor = Literal["os1-16", "os1-64", "os0-32", "vlp-16", "pandar-xt32"]
TimeSource = Literal["header", "log"]
DatasetFormat = Literal["parquet", "npz"]
Position = Literal["sensor", "base"]
Scaling = Literal["log", "sqrt", "linear"]
Method = Literal["svdd", "ocsvm", "iforest"]
Head = Literal["conv", "block"]
Keep = Literal["best", "last"]
Device = Literal["auto", "cpu", "cuda"]
ExportFormat = Literal["torchscript", "onnx"]
TableFormat = Literal["csv"]
RuleKind = Literal["steady", "paper"]
Fusion = Literal["paper", "variance"]
DEFAULT_FUSION = "variance"

# TrainConfig's defaults, for the same reason (the test compares them with TrainConfig()).
TRAIN_DEFAULTS = {
    "method": "svdd",
    "epochs": 100,
    "lr": 1e-5,
    "weight_decay": 1e-6,
    "batch_size": 64,
    "width": 8,
    "head": "conv",
    "centre_eps": 0.1,
    "keep": "best",
    "device": "auto",
    "seed": 0,
    "nu": 0.05,
    "trees": 200,
}
QUICK = {"epochs": 12, "lr": 1e-4}
# LabelConfig's defaults (the paper's labelling rule, but for the sight share at row ends) and
# HoughParams' image and region.
LABEL_DEFAULTS = {
    "shift_m": 5.0,
    "position": "sensor",
    "heading_gate_deg": 20.0,
    "headland_margin_m": 0.0,
    "sight_share": 0.5,
    "seed": 0,
}
LANE_HALF_WIDTH_M = 0.8  # IngestConfig's: half the width the robot sweeps (runs/lane.py)
HOUGH_DEFAULTS = {"size": 128, "roi_ahead_m": 10.0, "roi_half_width_m": 5.0, "scaling": "log"}
NETWORK_SIZES = (32, 64, 128, 256)  # the Hough image sizes model.network.channel_plan takes
CHAMPAGNE = (49.0608, 3.9408)
