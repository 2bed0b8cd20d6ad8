"""The whole study at smoke scale, on the local pool and on Ray, plus the grid's caching rules."""

import json
from pathlib import Path

import numpy as np
import pytest

from pursuit.cli import main
from pursuit.config import ConfigError, apply_overrides
from pursuit.experiments.study import config_hash, grid, study_config
from pursuit.learn.run_config import RunConfig
from pursuit.reports.figures import FIGURES
from pursuit.reproduce import prepare_study, reproduce


@pytest.fixture(scope="module")
def smoke_study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study")
    reproduce(out, study_config("smoke"), backend="local", workers=2)
    return out


def _tracking(run_dir: Path) -> dict:
    return {p.name: json.loads(p.read_text()) for p in sorted((run_dir / "analysis").glob("tracking_*.json"))}


def test_smoke_study_writes_every_figure_and_the_claims_table(smoke_study):
    report = (smoke_study / "report.md").read_text()
    assert "| claim | paper | this study | verdict | rule |" in report
    for stem in ("fig4ab_bases", "fig4cd_prediction", "fig5_tuning", "fig6_learning_curves", "fig8_frequency_traces",
                 "fig9_frequency_response", "fig10_gaze_heatmaps", "fig12_ablation", "appearance_robustness"):
        for ext in (".png", ".pdf", ".csv"):
            assert (smoke_study / "figures" / f"{stem}{ext}").stat().st_size > 0, stem + ext
        assert f"figures/{stem}.png" in report
    assert "not drawn" not in report
    assert "figures/tracking_video.gif" in report
    assert (smoke_study / "report.html").read_text().count("<img") >= 10
    for run in (smoke_study / "runs").iterdir():
        for payload in _tracking(run).values():
            assert all(np.isfinite(payload[c]).all() for c in ("vision_proprio", "vision", "proprio", "still_eye"))


def test_a_finished_study_is_cached_and_reruns_without_work(smoke_study):
    """Run again, a finished study trains and analyses nothing; with figures=False it draws no image either, and its
    report keeps the claims and the links to the images already drawn."""
    stamps = {p: p.stat().st_mtime_ns for p in (smoke_study / "runs").rglob("*.json") if p.name != "status.json"}
    images = {p: p.stat().st_mtime_ns for p in (smoke_study / "figures").iterdir() if p.suffix in (".png", ".pdf")}
    report = (smoke_study / "report.md").read_text()
    reproduce(smoke_study, study_config("smoke"), backend="local", workers=1, figures=False)
    assert stamps == {p: p.stat().st_mtime_ns for p in stamps}
    assert images and images == {p: p.stat().st_mtime_ns for p in images}
    assert (smoke_study / "report.md").read_text() == report


def test_figures_are_drawn_from_saved_artifacts_alone(smoke_study, tmp_path, capsys):
    runs = sorted(str(p) for p in (smoke_study / "runs").iterdir())
    assert main(["figure", "all", *runs, "--out", str(tmp_path)]) == 0
    # every figure is a PNG (the frequency analysis draws Figs. 8 and 9) except the video, a GIF
    assert len(list(tmp_path.glob("*.png"))) == len(FIGURES) and len(list(tmp_path.glob("*.gif"))) == 1
    assert main(["figure", "fig99", *runs, "--out", str(tmp_path)]) == 2


def test_ray_backend_gives_the_local_results(smoke_study, tmp_path, learner_diff):
    """The backend only runs the pipeline function somewhere else, so training alone (--train-only) shows it: the
    same learner, bit for bit, at every evaluation checkpoint."""
    pytest.importorskip("ray")
    study = study_config("smoke", ['architectures=["predictive"]'])
    reproduce(tmp_path, study, backend="ray", workers=1, train_only=True)
    (spec,) = grid(study)
    ray_run, local_run = tmp_path / "runs" / spec.run_id, smoke_study / "runs" / spec.run_id
    assert local_run.exists()  # same config, same hash
    for name in ("eval_0000000.pt", "eval_0000030.pt", "eval_0000060.pt"):
        assert learner_diff(ray_run / "checkpoints" / name, local_run / "checkpoints" / name) == [], name


def test_a_folder_holding_another_study_is_refused(tmp_path):
    prepare_study(tmp_path, study_config("smoke"))
    with pytest.raises(ConfigError, match="other settings.*trials"):
        prepare_study(tmp_path, study_config("smoke", ["trials=2"]))


@pytest.mark.parametrize("overrides, match", [
    (['architectures=["predictive", "bogus"]'], "bogus"),
    (['architectures=["sparse_coding"]'], "must include 'predictive'"),
    (["trials=0"], "trials"),
    (["curve.length_itt=3"], "unknown setting curve.length_itt"),
])
def test_bad_study_settings_name_the_problem(overrides, match):
    with pytest.raises(ConfigError, match=match):
        study_config("smoke", overrides)


def test_unknown_scale_is_refused():
    with pytest.raises(ConfigError, match="unknown scale 'huge'"):
        study_config("huge")


def test_runs_are_named_by_their_config_and_trials_differ_only_in_seed():
    specs = grid(study_config("paper"))
    assert len(specs) == 9 and specs[0].architecture == "predictive"
    assert len({s.run_id for s in specs}) == 9
    assert {s.config.seed for s in specs} == {0, 1, 2}
    again = grid(study_config("paper"))
    assert [s.run_id for s in specs] == [s.run_id for s in again]
    assert config_hash(specs[0].config) != config_hash(grid(study_config("paper", ["iterations=1000"]))[0].config)


def test_a_setting_added_later_keeps_at_its_default_the_names_of_runs_cached_before_it(monkeypatch):
    """learner.encoder.stage1_nodes at its default hashes as a config from before the setting existed (its
    serialised form without the key); set, it names another run."""
    import pursuit.experiments.study as study

    now = config_hash(RunConfig())
    real = study.to_dict

    def before_the_setting(cfg):
        d = real(cfg)
        del d["learner"]["encoder"]["stage1_nodes"]
        return d

    monkeypatch.setattr(study, "to_dict", before_the_setting)
    assert config_hash(RunConfig()) == now
    monkeypatch.undo()
    assert config_hash(apply_overrides(RunConfig(), ["learner.encoder.stage1_nodes=64"])) != now


def test_analyse_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert main(["analyse", str(tmp_path), "--scale", "smoke"]) == 2
    assert "holds no evaluation checkpoints" in capsys.readouterr().err


def test_a_run_killed_mid_training_resumes_to_the_same_results(smoke_study, tmp_path, train_killed_at):
    from pursuit.config import to_dict
    from pursuit.experiments.pipeline import run_pipeline
    from pursuit.experiments.study import run_folder
    from pursuit.learn.train import train

    study = study_config("smoke")
    spec = next(s for s in grid(study) if s.architecture == "sparse_coding")  # the cheapest run
    run_dir = run_folder(tmp_path, spec)
    train_killed_at(train, run_dir, spec.config, progress=False, at=45)  # "killed" after the 30-iteration resume checkpoint
    run_pipeline(str(run_dir), to_dict(spec.config), to_dict(study))
    assert _tracking(run_dir) == _tracking(run_folder(smoke_study, spec))


def test_trials_trained_together_per_process_give_the_runs_trained_alone(smoke_study, tmp_path, learner_diff):
    study = study_config("smoke", ['architectures=["predictive"]', "trials=2", "trials_per_process=2"])
    reproduce(tmp_path, study, backend="local", workers=1, train_only=True)
    specs = grid(study)
    alone = smoke_study / "runs" / specs[0].run_id  # trial 0 has the smoke study's config, so its folder name
    together = tmp_path / "runs" / specs[0].run_id
    for name in ("eval_0000000.pt", "eval_0000030.pt", "eval_0000060.pt"):
        assert learner_diff(together / "checkpoints" / name, alone / "checkpoints" / name) == [], name
    assert (tmp_path / "runs" / specs[1].run_id / "checkpoints" / "eval_0000060.pt").exists()


def test_study_progress_gives_an_eta_from_measured_rates_and_the_report_path(tmp_path):
    import io

    from pursuit.experiments.study import write_status
    from pursuit.reproduce import Progress

    dirs = {name: tmp_path / name for name in ("a", "b", "c")}
    for d in dirs.values():
        d.mkdir()
    write_status(dirs["a"], "train", iteration=100, of=1000)
    write_status(dirs["c"], "done")
    stream = io.StringIO()
    progress = Progress(dirs, iterations=1000, workers=2, report=tmp_path / "report.md", stream=stream)
    progress.first_seen["a"] = (0.0, 0)  # run a went from 0 to 100 iterations in 10 s: 10 it/s per worker
    statuses = {n: json.loads((d / "status.json").read_text()) if (d / "status.json").exists() else {}
                for n, d in dirs.items()}
    assert progress.training_eta(statuses, now=10.0) == "2 min"  # (900 + 1000) iterations at 2 x 10 it/s = 95 s
    progress({"done": ["c"], "running": ["a"], "queued": ["b"]})
    line = stream.getvalue()
    assert "done 1/3" in line and "a (train 0.1k/1k)" in line and f"report: {tmp_path / 'report.md'}" in line
