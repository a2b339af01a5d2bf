"""The decision rules: the paper's and the steady one, side by side, and `agrilog calibrate`."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from agrilog.errors import ConfigError, ModelFileError
from agrilog.evaluation.passes import crossings
from agrilog.model.rule import calibrate
from agrilog.model.steady import fit_steady
from agrilog.model.store import load_model


def _validation(rng):
    """Squared-distance-like scores: normal tight near zero, anomalous spread over decades."""
    normal = rng.lognormal(mean=np.log(0.02), sigma=0.3, size=1000)
    anomalous = rng.lognormal(mean=np.log(1.0), sigma=0.8, size=1000)
    scores = np.r_[normal, anomalous]
    return scores, np.r_[np.zeros(1000, bool), np.ones(1000, bool)]


def test_steady_band_is_soft_where_the_paper_rule_is_a_step():
    rng = np.random.default_rng(0)
    scores, anomalous = _validation(rng)
    rule, _ = calibrate(scores, anomalous)
    assert rule.kind == "steady" and rule.steady is not None
    assert rule.sigma_normal < rule.sigma_anomalous / 20  # the collapse the steady rule avoids
    # The lower half of the band (0.1 < s < 0.5), in log-score units: where in-row frames that
    # start to look odd lose confidence gradually rather than at once.
    grid = np.geomspace(scores.min(), scores.max(), 20000)
    step = np.log(grid[1] / grid[0])

    def lower_band(s):
        return float(np.sum((s > 0.1) & (s < 0.5)) * step)

    assert lower_band(rule.steady.s(grid, stateless=True)) > 5 * lower_band(rule.s(grid))
    # Both rules put the median normal score confident and the median anomalous one not.
    for kind in ("paper", "steady"):
        s = rule.s_of(np.array([0.02]), kind), rule.s_of(np.array([1.0]), kind)
        assert s[0][0] < 0.5 < s[1][0]


def test_steady_rule_does_not_flicker_on_a_noisy_ramp():
    rng = np.random.default_rng(1)
    rule, _ = calibrate(*_validation(rng))
    # A row end: the log score ramps from the normal to the anomalous median, with frame noise.
    ramp = np.linspace(np.log(0.02), np.log(1.0), 200)
    series = np.exp(np.r_[ramp, ramp[::-1]] + rng.normal(0, 0.35, 400))
    up_p, down_p = crossings(1 - rule.s_of(series, "paper"))
    up_s, down_s = crossings(1 - rule.s_of(series, "steady"))
    assert up_s.size + down_s.size <= 2 < up_p.size + down_p.size


def test_steady_rule_takes_negative_baseline_scores():
    rng = np.random.default_rng(2)
    scores = np.r_[rng.normal(-1, 0.1, 500), rng.normal(1, 0.5, 500)]
    rule = fit_steady(scores, np.r_[np.zeros(500, bool), np.ones(500, bool)])
    assert rule.transform == "identity"
    s = rule.s(np.array([-1.0, 1.0]), stateless=True)
    assert s[0] < 0.1 and s[1] > 0.9


def _edit_manifest(model_dir, edit):
    path = model_dir / "model.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


def test_old_model_json_loads_as_the_paper_rule(trained, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(trained[1].out_dir, old)

    def strip(m):
        m["rule"].pop("kind")
        m["rule"].pop("steady")

    _edit_manifest(old, strip)
    model = load_model(old)
    assert model.rule.kind == "paper" and model.rule.available() == ["paper"]
    with pytest.raises(ConfigError, match="only the paper's rule"):
        model.rule.kind_of("steady")


def test_a_steady_default_without_its_parameters_is_refused(trained, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(trained[1].out_dir, bad)
    _edit_manifest(bad, lambda m: m["rule"].pop("steady"))
    with pytest.raises(ModelFileError, match=r"rule\.steady is missing"):
        load_model(bad)


def test_export_refuses_the_steady_rule(trained, tmp_path):
    from agrilog.model.export import export_model

    model = load_model(trained[1].out_dir)
    with pytest.raises(ConfigError, match="steady rule cannot be exported"):
        export_model(model, "torchscript", tmp_path / "s.pt", rule="steady")
    assert not (tmp_path / "s.pt").exists()


def test_evaluate_reports_both_rules_and_steady_flickers_less(field_run, trained, tmp_path):
    from agrilog.evaluation.evaluate import evaluate

    sim, run_dir = field_run
    result = evaluate(run_dir, trained[1].out_dir, sim.field, ["all-test"], tmp_path / "r")
    passes = result.report["passes"]
    assert passes and all(set(p["rules"]) == {"steady", "paper"} for p in passes)
    assert result.report["model"]["rule_used"] == "steady"
    assert passes[0]["metrics"] == passes[0]["rules"]["steady"]
    steady = sum(p["rules"]["steady"]["extra_crossings"] for p in passes)
    paper = sum(p["rules"]["paper"]["extra_crossings"] for p in passes)
    assert steady <= len(passes) and steady <= paper
    assert all(p["rules"]["steady"]["in_row_confident"] >= 0.9 for p in passes)
    assert "steady rule" in (tmp_path / "r" / "report.html").read_text()


def test_calibrate_recovers_a_wrong_threshold(field_run, trained, tmp_path):
    from agrilog.model.score import score_run, with_rule
    from agrilog.runs.run import load_run
    from tests.test_cli_json import run_json

    sim, run_dir = field_run
    wrong = tmp_path / "wrong"
    shutil.copytree(trained[1].out_dir, wrong)

    def shift_scale(m):  # as if trained on a sensor whose scores run 100 times lower
        m["rule"]["threshold"] /= 100
        m["rule"]["steady"]["centre"] -= np.log(100)
        m["rule"]["steady"]["median_normal"] -= np.log(100)
        m["rule"]["steady"]["median_anomalous"] -= np.log(100)

    _edit_manifest(wrong, shift_scale)
    fixed = tmp_path / "fixed"
    summary = run_json("calibrate", wrong, run_dir, "--field", sim.field, "--out", fixed)
    assert summary["counts"]["normal"] > 50 and summary["counts"]["anomalous"] > 50
    assert summary["after"]["calibration"]["runs"][0]["path"] == str(run_dir)
    # the scores figure drawn anew with the new rule; the network's training curves kept
    assert (fixed / "scores.png").read_bytes() != (wrong / "scores.png").read_bytes()
    assert (fixed / "training.png").read_bytes() == (wrong / "training.png").read_bytes()
    run = load_run(run_dir)
    models = load_model(wrong), load_model(fixed)
    scored = [score_run(run, model) for model in models]
    np.testing.assert_allclose(scored[0]["score"], scored[1]["score"])  # the network is untouched
    core = None
    for kind in ("paper", "steady"):
        before, after = (with_rule(f, m, kind) for f, m in zip(scored, models, strict=True))
        core = before["in_row_flag"].fillna(0).astype(bool).to_numpy()
        assert (before["delta"][core] >= 0.5).mean() < 0.5
        assert (after["delta"][core] >= 0.5).mean() > 0.7  # flag frames, row ends included
        assert (after["delta"][~core] < 0.5).mean() > 0.5
    assert core is not None
    # On the train rows alone: fewer frames, the rows recorded, the test rows left unseen.
    part = tmp_path / "part"
    some = run_json(
        "calibrate", wrong, run_dir, "--field", sim.field, "--row", "all-train", "--out", part
    )
    assert 20 <= some["counts"]["normal"] < summary["counts"]["normal"]
    features = json.loads(sim.field.read_text())["features"]
    trains = [f["properties"]["id"] for f in features if f["properties"].get("role") == "train"]
    assert some["after"]["calibration"]["rows"] == trains
    assert some["after"]["threshold"] != summary["before"]["threshold"]
    # The health envelope is refitted on the same normal frames, from the run's statistics.
    health = load_model(part).health
    assert health is not None and health.fitted_on["runs"] == [str(run_dir)]
    assert some["health_frames"] == health.fitted_on["frames"] > 0
    assert health.fitted_on["frames"] <= some["counts"]["normal"] < summary["counts"]["normal"]
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    args = ["calibrate", str(wrong), str(run_dir), "--field", str(sim.field), "--row", "r99"]
    refused = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "none")])
    assert refused.exit_code != 0 and "no row 'r99'" in refused.output
    assert not (tmp_path / "none").exists()
    # Reviewed on the rows it was calibrated on, a model's figures are not held out: said.
    for model, said in ((fixed, True), (part, False)):
        review = ["evaluate", str(run_dir), "--model", str(model), "--field", str(sim.field)]
        result = CliRunner().invoke(
            app, [*review, "--row", "all-test", "--out", str(tmp_path / f"ev-{model.name}")]
        )
        assert result.exit_code == 0, result.output
        warned = " ".join(result.output.split())
        assert ("its rule was calibrated (agrilog calibrate) on this run's rows" in warned) is said


def test_sight_share_makes_headland_frames_that_see_rows_transition(field_run):
    from agrilog.geo.field import load_field
    from agrilog.labels.config import LabelConfig
    from agrilog.labels.label import label_frames
    from agrilog.runs.run import load_run

    sim, run_dir = field_run
    run = load_run(run_dir)
    field = load_field(sim.field, run.projection)
    paper = label_frames(run, field, LabelConfig(sight_share=0.0))["label"].to_numpy()
    sight = label_frames(run, field, LabelConfig(sight_share=0.5))["label"].to_numpy()
    changed = paper != sight
    assert changed.any()
    assert set(paper[changed]) == {"anomalous"} and set(sight[changed]) == {"transition"}
    # A share of 1 asks the whole region to lie in the rows: fewer frames move than at 0.5.
    strict = label_frames(run, field, LabelConfig(sight_share=1.0))["label"].to_numpy()
    assert (paper != strict).sum() < changed.sum()
    with pytest.raises(ConfigError, match="sight-share"):
        LabelConfig(sight_share=1.5).check()


def test_calibrate_refuses_a_network_that_ranks_the_field_backwards(
    field_run, trained, tmp_path, monkeypatch
):
    # A narrow field's model on a wide field can score the U-turns below the rows (ranking AUC
    # 0.07 in a trial): calibrate wrote a model.json that every command then refused. The
    # network's scores are turned round here, as such a field turns them.
    from agrilog.errors import TrainingError
    from agrilog.model import recalibrate

    real = recalibrate.score_run

    def backwards(*args, **kwargs):
        scored = real(*args, **kwargs)
        return scored.assign(score=-scored["score"])

    monkeypatch.setattr(recalibrate, "score_run", backwards)
    sim, run_dir = field_run
    out = tmp_path / "calibrated"
    with pytest.raises(TrainingError, match=r"scores this field's U-turns below its rows"):
        recalibrate.calibrate_model(trained[1].out_dir, [run_dir], sim.field, out)
    assert not out.exists() and not list(tmp_path.glob(".calibrated*"))


def test_calibrate_says_the_steady_rule_in_scores_as_train_does(field_run, small_trained, tmp_path):
    # calibrate's summary gave the steady rule's centre in log score ("steady centre 2.85")
    # beside th in score, while train's says "delta 0.5 at score 17.3" for the same rule.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    model_dir = small_trained[1].out_dir
    out = tmp_path / "here"
    args = ["calibrate", str(model_dir), str(run_dir), "--field", str(sim.field)]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    said = " ".join(result.stdout.split())
    for kind, path in (("before", model_dir), ("after", out)):
        steady = load_model(path).rule.steady
        assert f"{kind}: th " in said
        assert f"steady delta 0.5 at score {steady.score_at(0.5):.4g}" in said


def test_a_baselines_train_summary_names_its_default_rule_whole(small_dataset, tmp_path):
    # ocsvm's steady rule (on raw scores, negative: not on logs) was said without "(the
    # default)", its soft band or its play, though scoring applies it by default.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    out = tmp_path / "ocsvm"
    args = ["train", str(small_dataset), "--out", str(out), "--method", "ocsvm"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    rule = load_model(out).rule
    assert rule.kind == "steady" and rule.steady.transform == "identity"
    said = " ".join(result.stdout.split())
    steady = rule.steady
    assert (
        f"the steady rule (the default): delta 0.5 at score {steady.score_at(0.5):.4g}, soft "
        f"from {steady.score_at(0.02):.4g} to {steady.score_at(0.98):.4g}, held against "
        f"flicker by a play of {steady.play:.3g} in score"
    ) in said
