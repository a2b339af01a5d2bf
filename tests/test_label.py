"""Labelling: labels follow the rule, splits keep the test rows apart, datasets round trip."""

import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
import shapely.geometry

from agrilog.datasets.dataset import load_dataset
from agrilog.geo.field import load_field
from agrilog.hough.transform import HoughParams
from agrilog.labels.config import LabelConfig
from agrilog.labels.label import label_runs
from agrilog.manifest import load_schema, validate
from agrilog.runs.run import load_run

from .figure_checks import X0, Y0, assert_labels_apart, close_rows

SHIFT = 5.0
GATE = np.radians(20.0)


def truth_labels(sim) -> pd.DataFrame:
    """The paper's rule, applied independently in the simulator's field frame to the true pose."""
    truth = pd.read_parquet(sim.truth)
    vineyard = sim.vineyard
    su, sv = vineyard.to_field(truth["sensor_x"].to_numpy(), truth["sensor_y"].to_numpy())
    yaw = truth["yaw"].to_numpy() - vineyard.bearing
    across = np.abs(np.sin(yaw))  # |sin| of the angle to the row axis (+u or -u)
    label = np.full(len(truth), "anomalous", dtype=object)
    for row in vineyard.worked_rows:
        lo, hi = sorted((row.u_start, row.u_end))
        corridor = (np.abs(sv - row.v) < vineyard.spacing / 2) & (su >= lo) & (su <= hi)
        label[corridor] = "transition"
        normal = corridor & (su >= lo + SHIFT) & (su <= hi - SHIFT) & (across <= np.sin(GATE))
        label[normal] = "normal"
    return pd.DataFrame({"stamp_ns": truth["stamp_ns"], "expected": label})


def test_labels_agree_with_truth(labelled, field_run):
    from agrilog.geo.field import load_field
    from agrilog.labels.label import label_frames
    from agrilog.runs.run import load_run

    sim, result = labelled
    run = load_run(field_run[1])
    field = load_field(sim.field, run.projection)
    paper = label_frames(run, field, LabelConfig(sight_share=0.0))
    merged = paper.merge(truth_labels(sim), on="stamp_ns", how="inner")
    assert len(merged) == len(paper) == len(result.samples)
    agreement = (merged["label"] == merged["expected"]).mean()
    assert agreement >= 0.98, merged.groupby(["expected", "label"]).size()
    # The default labelling differs from the paper's only where a U-turn frame sees the rows.
    both = result.samples.merge(
        paper[["stamp_ns", "label"]], on="stamp_ns", suffixes=("", "_paper")
    )
    changed = (both["label"] != both["label_paper"]).to_numpy()
    assert changed.any()
    assert set(both["label_paper"][changed]) == {"anomalous"}
    assert set(both["label"][changed]) == {"transition"}
    assert result.manifest["sight_transitions"] == changed.sum() == both["by_sight"].sum()
    assert not paper["by_sight"].any()
    for label in ("normal", "transition", "anomalous"):
        assert (result.samples["label"] == label).sum() > 20


def test_splits_keep_test_rows_apart(labelled):
    _, result = labelled
    samples = result.samples
    roles = {r["id"]: r["role"] for r in result.manifest["rows"]}
    assert sorted(roles.values()) == ["test", "train", "train", "val"]
    on_test = samples["row_id"].map(roles) == "test"
    assert on_test.any()
    assert (samples.loc[on_test, "split"] == "test").all()
    assert (
        not samples.loc[samples["split"].isin(["train", "val"]), "row_id"]
        .map(roles)
        .eq("test")
        .any()
    )
    train = samples[samples["split"] == "train"]
    assert (train["label"] == "normal").all() and (train["row_id"].map(roles) == "train").all()
    val = samples[samples["split"] == "val"]
    assert (val["label"] == "normal").sum() == (val["label"] == "anomalous").sum() > 0
    assert "transition" not in set(samples.loc[samples["split"].isin(["train", "val"]), "label"])
    counts = result.manifest["counts"]
    assert counts["val"]["normal"] == result.manifest["balance"]["val_each"]


def test_manifest_matches_schema_and_samples(labelled):
    _, result = labelled
    manifest = json.loads((result.out_dir / "dataset.json").read_text())
    validate(manifest, "dataset", where="dataset.json")
    total = sum(sum(c.values()) for c in manifest["counts"].values())
    assert total == manifest["samples"] == len(result.samples)
    assert manifest["hough"]["count_scale"] > 1
    assert len(manifest["inputs"]["fields"][0]["sha256"]) == 64
    assert load_schema("dataset")["properties"]["hough"]


def test_parquet_and_npz_round_trip(labelled, field_run, tmp_path):
    sim, result = labelled
    _, run_dir = field_run
    npz = label_runs([run_dir], sim.field, tmp_path / "npz", fmt="npz")
    a, b = load_dataset(result.out_dir), load_dataset(npz.out_dir)
    assert a.images.shape == b.images.shape == (len(result.samples), 128, 128)
    assert a.images.dtype == b.images.dtype == np.float32
    np.testing.assert_array_equal(a.images, b.images)
    pd.testing.assert_frame_equal(
        a.samples.astype(str).reset_index(drop=True), b.samples.astype(str).reset_index(drop=True)
    )
    assert a.images.min() >= 0 and a.images.max() <= 1 and a.images.std() > 0
    # Other tools read the files without agrilog.
    # Hive-partitioned by run: pyarrow (and DuckDB, Spark) read the directory as it is.
    plain = pd.read_parquet(result.out_dir / "samples")
    assert len(plain["image"].iloc[0]) == 128 * 128
    assert set(plain["run"].astype(str)) == set(a.samples["run"])
    assert sorted(plain["sample"]) == list(range(len(a.samples)))
    with np.load(npz.out_dir / "samples.npz", allow_pickle=False) as arrays:
        assert arrays["images"].shape == a.images.shape
        assert set(arrays["split"]) <= {"train", "val", "test", "unused"}


def test_normal_images_differ_from_anomalous(labelled):
    _, result = labelled
    data = load_dataset(result.out_dir)
    labels = data.samples["label"].to_numpy()
    normal, anomalous = data.images[labels == "normal"], data.images[labels == "anomalous"]
    # A row is a few strong peaks; the headland spreads votes or has few points.
    assert normal.max(axis=(1, 2)).mean() > anomalous.max(axis=(1, 2)).mean()


def test_preview_files_are_valid(labelled):
    _, result = labelled
    # the summary names them (label's terminal summary printed none of them)
    assert [p.name for p in result.summary.preview_files] == [
        "preview_samples.png", "preview_map.png", "labels.geojson",
    ]  # fmt: skip
    for name in ("preview_samples.png", "preview_map.png"):
        path = result.out_dir / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 200 and image.shape[1] > 200 and image.std() > 0.01
    document = json.loads((result.out_dir / "labels.geojson").read_text())
    assert document["type"] == "FeatureCollection"
    labels = {f["properties"]["label"] for f in document["features"]}
    assert labels == {"normal", "transition", "anomalous"}
    for feature in document["features"][:50]:
        geometry = shapely.geometry.shape(feature["geometry"])
        assert geometry.is_valid
        lon, lat = geometry.coords[0][:2] if geometry.geom_type != "Point" else geometry.coords[0]
        assert -180 <= lon <= 180 and -90 <= lat <= 90


def test_csv_field_gives_the_same_labels(labelled, field_run, tmp_path):
    sim, result = labelled
    _, run_dir = field_run
    features = json.loads(sim.field.read_text())["features"]
    rows = [
        {
            "id": f["properties"]["id"],
            "start_lat": f["geometry"]["coordinates"][0][1],
            "start_lon": f["geometry"]["coordinates"][0][0],
            "end_lat": f["geometry"]["coordinates"][-1][1],
            "end_lon": f["geometry"]["coordinates"][-1][0],
            "role": f["properties"].get("role"),
            "spacing_m": f["properties"].get("spacing_m"),
        }
        for f in features
    ]
    csv = tmp_path / "field.csv"
    pd.DataFrame(rows).to_csv(csv, index=False)
    again = label_runs([run_dir], csv, tmp_path / "csv-ds", fmt="npz")
    assert (again.samples["label"].to_numpy() == result.samples["label"].to_numpy()).all()
    assert again.manifest["counts"] == result.manifest["counts"]
    # A spreadsheet's export in much of Europe: semicolons, decimal commas, a byte-order mark.
    european = tmp_path / "field-eu.csv"
    pd.DataFrame(rows).to_csv(european, index=False, sep=";", decimal=",", encoding="utf-8-sig")
    assert "49,0" in european.read_text(encoding="utf-8-sig")
    projection = load_run(run_dir).projection
    same, eu = load_field(csv, projection), load_field(european, projection)
    assert [r.row_id for r in eu.rows] == [r.row_id for r in same.rows]
    assert [r.line.coords[:] for r in eu.rows] == [r.line.coords[:] for r in same.rows]
    assert [(r.role, r.spacing_m) for r in eu.rows] == [(r.role, r.spacing_m) for r in same.rows]
    # Headers as people type them: capitals, a space after each comma; ids with leading zeros.
    typed = tmp_path / "field-typed.csv"
    table = pd.DataFrame(rows).assign(id=[f"0{r['id']}" for r in rows])
    table.to_csv(typed, index=False, header=[c.upper() for c in table.columns], sep=",")
    typed.write_text(typed.read_text().replace(",", ", "))
    loose = load_field(typed, projection)
    assert [r.row_id for r in loose.rows] == [f"0{r.row_id}" for r in same.rows]
    assert [r.line.coords[:] for r in loose.rows] == [r.line.coords[:] for r in same.rows]
    # A GeoJSON with a byte-order mark, as some Windows tools write it.
    marked = tmp_path / "field-bom.geojson"
    marked.write_text(sim.field.read_text(), encoding="utf-8-sig")
    assert [r.row_id for r in load_field(marked, projection).rows] == [r.row_id for r in same.rows]


def test_same_seed_same_split(labelled, field_run, tmp_path):
    sim, result = labelled
    _, run_dir = field_run
    again = label_runs([run_dir], sim.field, tmp_path / "again", fmt="npz")
    assert (again.samples["split"].to_numpy() == result.samples["split"].to_numpy()).all()


def test_base_position_labels_later_than_sensor(labelled, field_run, tmp_path):
    sim, result = labelled
    _, run_dir = field_run
    base = label_runs(
        [run_dir], sim.field, tmp_path / "base", config=LabelConfig(position="base"), fmt="npz"
    )
    # The LiDAR sits ahead of the base, so a row's normal zone is entered earlier by the sensor.
    sensor_first = result.samples.loc[result.samples["label"] == "normal", "stamp_ns"].min()
    base_first = base.samples.loc[base.samples["label"] == "normal", "stamp_ns"].min()
    assert sensor_first < base_first


@pytest.mark.parametrize("shift", [0.0, 8.0])
def test_shift_moves_the_normal_zone(field_run, tmp_path, shift):
    sim, run_dir = field_run
    out = label_runs(
        [run_dir], sim.field, tmp_path / "s", config=LabelConfig(shift_m=shift), fmt="npz"
    )
    normal = out.samples[out.samples["label"] == "normal"]
    lengths = {r["id"]: r["length_m"] for r in out.manifest["rows"]}
    along = normal["along_m"].to_numpy()
    limit = normal["row_id"].map(lengths).to_numpy()
    # Sensor positions of normal samples lie between the shifted end points (1 cm RTK noise).
    assert (along >= shift - 0.05).all() and (along <= limit - shift + 0.05).all()


def test_two_fields_keep_their_rows_apart(labelled, field_run, sim_factory, tmp_path):
    from agrilog.runs.ingest import ingest

    sim, _ = labelled
    _, run_dir = field_run
    wide = sim_factory(vineyard="wide", rows=3, row_length=(15.0, 15.0), seed=4)
    wide_run = ingest([wide.log], tmp_path / "wide-run").run_dir
    small = HoughParams(n_theta=32, n_rho=32)  # labels do not depend on the image size
    both = label_runs(
        [run_dir, wide_run], [sim.field, wide.field], tmp_path / "both", fmt="npz", hough=small
    )
    rows = [r["id"] for r in both.manifest["rows"]]
    assert len(rows) == 7 and len(set(rows)) == 7
    prefixes = {r.rsplit("/", 1)[0] for r in rows}
    assert len(prefixes) == 2 and all(p.endswith("/field") for p in prefixes)
    per_run = both.samples.groupby("run")["row_id"].apply(
        lambda s: {r.rsplit("/", 1)[0] for r in s}
    )
    assert sorted(len(p) for p in per_run) == [1, 1] and set.union(*per_run) == prefixes
    # Each field has its own test row; the narrow run's labels do not change.
    assert sorted(r["role"] for r in both.manifest["rows"]).count("test") == 2
    narrow = both.samples[both.samples["run"] == run_dir.name]
    assert (narrow["label"].to_numpy() == result_labels(labelled)).all()
    assert len(both.manifest["inputs"]["fields"]) == 2


def result_labels(labelled):
    return labelled[1].samples["label"].to_numpy()


def test_a_dataset_names_its_runs_whatever_directory_it_is_trained_from(
    field_run, tmp_path, monkeypatch
):
    from agrilog.model.health import fit_health

    sim, run_dir = field_run
    monkeypatch.chdir(run_dir.parent)  # labelled with a relative run path
    result = label_runs(
        [Path(run_dir.name)], sim.field, tmp_path / "ds", hough=HoughParams(n_theta=32, n_rho=32)
    )
    manifest = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert manifest["inputs"]["runs"][0]["path"] == str(run_dir.resolve())
    monkeypatch.chdir(tmp_path)  # and trained from elsewhere: the health fit still finds it
    warnings: list[str] = []
    samples = load_dataset(result.out_dir).samples
    assert fit_health(manifest, samples, warnings) is not None and not warnings


def test_the_summary_says_which_field_labelled_which_run(field_run, tmp_path):
    import shutil

    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    runs = tmp_path / "runs"
    for name in ("b-run", "a-run"):
        shutil.copytree(run_dir, runs / name)
    fields = [tmp_path / f"{name}.geojson" for name in ("first", "second")]
    for field in fields:
        shutil.copy(sim.field, field)
    args = ["label", str(runs), "--field", str(fields[0]), "--field", str(fields[1])]
    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "d"), "-q"])
    assert result.exit_code == 0, result.output
    said = " ".join(result.stdout.split())
    # The folder's runs come sorted: a-run takes the first field, b-run the second.
    assert f"{runs / 'a-run'} labelled with {fields[0]}" in said, said
    assert f"{runs / 'b-run'} labelled with {fields[1]}" in said, said


def test_roles_label_picked_for_a_field_without_any_are_the_models_later(field_run, tmp_path):
    # The README lets roles be left out: label picks them. `--row all-test` of the same file
    # then means the row picked as test (the model never saw it), not "no row has role test".
    from typer.testing import CliRunner

    from agrilog.cli.main import app
    from agrilog.model.train import train_model

    from .conftest import FAST

    sim, run_dir = field_run
    geojson = json.loads(Path(sim.field).read_text())
    for feature in geojson["features"]:
        feature["properties"].pop("role", None)
    field = tmp_path / "no_roles.geojson"
    field.write_text(json.dumps(geojson))
    dataset = label_runs([run_dir], field, tmp_path / "ds", hough=HoughParams(n_theta=32, n_rho=32))
    picked = {r["id"]: r["role"] for r in dataset.manifest["rows"]}
    model = train_model(dataset.out_dir, tmp_path / "m", config=FAST)
    assert model.manifest["field_roles"][0]["roles"] == picked
    result = CliRunner().invoke(
        app,
        ["evaluate", str(run_dir), "--model", str(model.out_dir), "--field", str(field),
         "--row", "all-test", "--out", str(tmp_path / "ev"), "-q", "--json"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    evaluated = {p["row"] for p in json.loads(result.stdout)["report"]["passes"]}
    assert evaluated == {row for row, role in picked.items() if role == "test"}


def _moved_north(field: Path, out: Path, degrees: float, rows: tuple[str, ...] = ()) -> Path:
    """The field file with its rows (or those named) moved `degrees` of latitude north."""
    geojson = json.loads(Path(field).read_text())
    for feature in geojson["features"]:
        if not rows or feature["properties"]["id"] in rows:
            coords = feature["geometry"]["coordinates"]
            feature["geometry"]["coordinates"] = [[lon, lat + degrees] for lon, lat in coords]
    out.write_text(json.dumps(geojson))
    return out


def test_label_names_the_rows_no_run_drives(field_run, tmp_path):
    # Rows r02 and r03 moved 55 km away: label said only "the validation split is empty".
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    far = _moved_north(sim.field, tmp_path / "far.geojson", 0.5, rows=("r02", "r03"))
    out = tmp_path / "ds"
    args = ["label", str(run_dir), "--field", str(far), "--out", str(out), "--hough-size", "32"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    (warning,) = [
        w for w in json.loads((out / "dataset.json").read_text())["warnings"] if "r02" in w
    ]
    assert "rows r02, r03" in warning and "no frame of the runs lies on them" in warning
    assert str(far) in warning
    assert "rows r02, r03" in " ".join(result.output.split())


def test_label_names_the_field_whose_train_rows_no_run_drives(field_run, tmp_path):
    # Every row moved 330 m away: the refusal said no frame lies on a train row, of no file.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    far = _moved_north(sim.field, tmp_path / "far.geojson", 0.003)
    out = tmp_path / "ds"
    args = ["label", str(run_dir), "--field", str(far), "--out", str(out), "--hough-size", "32"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1 and not out.exists()
    said = " ".join(result.output.split())
    assert "no frame of the runs lies on a train row of" in said and far.name in said


def test_label_says_when_the_field_datum_may_be_why_no_row_is_driven(field_run, tmp_path):
    # A field in a datum PROJ knows no shift for: its rows may sit metres off, and the refusal
    # that finds no frame on them is where that matters.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    far = _moved_north(sim.field, tmp_path / "far.geojson", 0.003)
    document = json.loads(far.read_text())
    document["crs"] = {"type": "name", "properties": {"name": "+proj=longlat +ellps=intl"}}
    far.write_text(json.dumps(document))
    out = tmp_path / "ds"
    args = ["label", str(run_dir), "--field", str(far), "--out", str(out), "--hough-size", "32"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1 and not out.exists()
    said = " ".join(result.output.split())
    assert "(is it the runs' field?); PROJ knows no datum shift from unknown" in said


def test_label_warns_of_frames_beside_the_rows_outside_every_corridor(field_run, tmp_path):
    # A field without row r03: its in-row frames became U-turns, and val's, without a word.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    geojson = json.loads(Path(sim.field).read_text())
    geojson["features"] = [f for f in geojson["features"] if f["properties"]["id"] != "r03"]
    lacking = tmp_path / "lacking.geojson"
    lacking.write_text(json.dumps(geojson))
    for field, name in ((sim.field, "whole"), (lacking, "lacking")):
        args = ["label", str(run_dir), "--field", str(field), "--out", str(tmp_path / name)]
        result = CliRunner().invoke(app, [*args, "--hough-size", "32"])
        assert result.exit_code == 0, result.output
    warnings = json.loads((tmp_path / "lacking" / "dataset.json").read_text())["warnings"]
    (warning,) = [w for w in warnings if "beside its rows" in w]
    assert str(lacking) in warning and "missing from the field" in warning
    whole = json.loads((tmp_path / "whole" / "dataset.json").read_text())["warnings"]
    assert not [w for w in whole if "beside its rows" in w]


def test_label_warns_of_rows_that_run_past_the_rows_the_log_flags(field_run, tmp_path):
    # Each row surveyed 60 % longer at both ends: the headland's U-turns became normal frames.
    sim, run_dir = field_run
    geojson = json.loads(Path(sim.field).read_text())
    for feature in geojson["features"]:
        line = np.asarray(feature["geometry"]["coordinates"], float)
        step = line[-1] - line[0]
        feature["geometry"]["coordinates"] = [
            (line[0] - 0.6 * step).tolist(),
            (line[-1] + 0.6 * step).tolist(),
        ]
    longer = tmp_path / "longer.geojson"
    longer.write_text(json.dumps(geojson))
    whole = label_runs([run_dir], sim.field, tmp_path / "whole", fmt="npz")
    assert not [w for w in whole.manifest["warnings"] if "in-row flag" in w]
    long = label_runs([run_dir], longer, tmp_path / "long", fmt="npz")
    (warning,) = [w for w in long.manifest["warnings"] if "in-row flag" in w]
    assert "run past the rows the robot drove" in warning


def test_a_curved_row_is_followed_along_its_own_line():
    # A contour row surveyed as a polyline: an arc of 100 m chord and 12 m sagitta turns 27
    # degrees off its chord at the ends. A robot that follows it is normal the length of its
    # shifted zone; the chord alone sent its first and last metres to transition.
    from shapely.geometry import LineString

    from agrilog.geo.field import Field, Row
    from agrilog.labels.zones import label_positions, row_zones

    chord, sagitta = 100.0, 12.0
    radius = (chord**2 / 4 + sagitta**2) / (2 * sagitta)
    half = np.arcsin(chord / 2 / radius)
    theta = np.linspace(np.pi / 2 + half, np.pi / 2 - half, 200)
    arc = np.column_stack([radius * np.cos(theta), radius * np.sin(theta) - radius + sagitta])
    row = Row("r1", None, 2.5, LineString(arc))
    zones = row_zones(Field(Path("contour.geojson"), (row,), 32631), shift=5.0)
    inside = (theta < np.pi / 2 + half - 6 / radius) & (theta > np.pi / 2 - half + 6 / radius)
    tangent = theta - np.pi / 2  # heading along the arc, clockwise
    labels = label_positions(arc[:, 0], arc[:, 1], tangent, zones, np.radians(20.0))["label"]
    assert (labels[inside] == "normal").all()
    # Heading across the row at the same points is still no normal frame.
    across = label_positions(arc[:, 0], arc[:, 1], tangent + np.pi / 2, zones, np.radians(20.0))
    assert (across["label"][inside] == "transition").all()


def test_the_preview_maps_row_labels_do_not_overlap(tmp_path, monkeypatch):
    # Three rows 1 m apart, each labelled at its start point: "r01", "r02" and "r03" ran into
    # one another ("r0r0203") on label's preview map.
    from types import SimpleNamespace

    from matplotlib.figure import Figure

    from agrilog.geo.field import Field
    from agrilog.labels.preview import _map

    saved = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: saved.append(fig))
    rows = close_rows()
    samples = pd.DataFrame({"run": "r", "label": "normal", "x": [X0 + 10], "y": [Y0 + 40]})
    runs = [SimpleNamespace(path=tmp_path / "r")]
    _map(tmp_path / "map.png", runs, [Field(tmp_path / "f.geojson", rows, 32631)], samples, 5.0)
    (fig,) = saved
    assert_labels_apart(fig, {r.row_id for r in rows})
