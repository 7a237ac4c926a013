"""``sim-fleet experiment``: every experiment in its tiny configuration (real MuJoCo scouts on the onboard
estimator, a few simulated seconds each), the shape of results.json, the figures report.md names, resume,
and the numbers the issue pins (finite elevation RMSE below 0.1 m, slip totals equal to the pipeline's
counters, fits with five coefficients, a route's metrics independent of the other scouts)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_fleet.cli import main as cli_main
from sim_fleet.experiments import drift, lunar_routes, ramps, slopes, transfer
from sim_fleet.experiments.options import ExperimentOptions
from sim_fleet.experiments.output import FIGURE_RE
from sim_fleet.experiments.runs import DONE_FILE, RUNS_DIR, RunSpec, is_done, run_folder
from sim_fleet.experiments.stats import kendall_w, polyfit, ranks_ascending, summarize

pytestmark = pytest.mark.slow


def _opts(out: Path) -> ExperimentOptions:
    return ExperimentOptions(out=out, size="tiny", jobs=2, progress=False)


@pytest.fixture(scope="module")
def exp_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("experiments")


@pytest.fixture(scope="module")
def ramps_doc(exp_dir: Path) -> dict[str, Any]:
    return ramps.run(_opts(exp_dir / "ramps"))


@pytest.fixture(scope="module")
def slopes_doc(exp_dir: Path) -> dict[str, Any]:
    return slopes.run(_opts(exp_dir / "slopes"))


@pytest.fixture(scope="module")
def lunar_doc(exp_dir: Path) -> dict[str, Any]:
    return lunar_routes.run(_opts(exp_dir / "lunar"))


@pytest.fixture(scope="module")
def drift_doc(exp_dir: Path) -> dict[str, Any]:
    return drift.run(_opts(exp_dir / "drift"))


@pytest.fixture(scope="module")
def transfer_doc(exp_dir: Path, lunar_doc: dict[str, Any]) -> dict[str, Any]:
    """Transfer's fresh scouts are lunar-routes' runs (the same specs): its folder starts with them."""
    out = exp_dir / "transfer"
    shutil.copytree(exp_dir / "lunar" / RUNS_DIR, out / RUNS_DIR)
    return transfer.run(_opts(out))


def _check_outputs(out: Path, doc: dict[str, Any], name: str) -> None:
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["experiment"] == name
    assert set(on_disk) >= {"runs", "results", "size", "state_estimate", "failed_runs"}
    assert on_disk["failed_runs"] == {}
    for rid, run in on_disk["runs"].items():
        assert run["state_estimate"] == "ekf"
        assert isinstance(run["seed"], int) and run["meta"], rid
        assert run["sim_time_s"] > 0 and not run["fell"], rid
    report = (out / "report.md").read_text()
    figures = FIGURE_RE.findall(report)
    assert figures, "the report shows its figures"
    for fig in figures:
        assert (out / fig).stat().st_size > 1000, fig
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(doc["runs"]) == len(on_disk["runs"])


def test_ramps(exp_dir: Path, ramps_doc: dict[str, Any]) -> None:
    _check_outputs(exp_dir / "ramps", ramps_doc, "ramps")
    res = ramps_doc["results"]
    for angle, v in res["by_angle"].items():
        assert v["rmse_m"]["n"] == 2
        for rmse in v["rmse_m"]["values"]:
            assert math.isfinite(rmse) and 0.0 < rmse < 0.1, (angle, rmse)
        assert set(v["segments"]) == {"flat", "ascent", "platform", "descent"}
        assert set(v["claims"]) == set(ramps.CLAIM_TEXT)
    for run in res["per_run"].values():  # the tiny walk starts on the flat and climbs onto the ascent
        assert run["segments"]["flat"]["cells"] > 0 and run["segments"]["ascent"]["cells"] > 0
        assert run["segments"]["ascent"]["elevation"] > run["segments"]["flat"]["elevation"]


def test_resume_skips_finished_runs(exp_dir: Path, ramps_doc: dict[str, Any]) -> None:
    again = ramps.run(_opts(exp_dir / "ramps"))
    assert again["ran_now"] == []
    assert sorted(again["resumed"]) == sorted(ramps_doc["runs"])
    assert again["results"]["by_angle"]["10"]["rmse_m"]["values"] == ramps_doc["results"]["by_angle"]["10"][
        "rmse_m"]["values"]


def test_a_changed_or_unfinished_run_is_not_done(exp_dir: Path, ramps_doc: dict[str, Any]) -> None:
    opts = _opts(exp_dir / "ramps")
    spec = ramps.plan(opts, ramps.Design.for_options(opts))[0]
    assert is_done(opts.out, spec)
    changed = RunSpec(spec.job.__class__(**{**spec.job.__dict__, "duration_s": spec.job.duration_s + 1}),
                      spec.policies, spec.meta)
    assert changed.run_id == spec.run_id and not is_done(opts.out, changed)
    other = RunSpec(spec.job.__class__(**{**spec.job.__dict__, "agent": "never-run"}), spec.policies, spec.meta)
    assert not is_done(opts.out, other)
    done = run_folder(opts.out, spec.run_id) / DONE_FILE
    text = done.read_text()
    done.write_text("{not json")
    try:
        assert not is_done(opts.out, spec)
    finally:
        done.write_text(text)


def test_report_only_reports_without_running(exp_dir: Path, ramps_doc: dict[str, Any],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = exp_dir / "ramps-report-only"
    out.mkdir()
    shutil.copytree(exp_dir / "ramps" / RUNS_DIR / "ramp10-run1", out / RUNS_DIR / "ramp10-run1")
    assert cli_main(["experiment", "ramps", "--tiny", "--report-only", "--no-progress", "--out", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert list(doc["runs"]) == ["ramp10-run1"]
    assert doc["failed_runs"] == {"ramp10-run2": "not yet run"}
    assert "1 runs (0 now, 1 resumed)" in capsys.readouterr().out


def test_slopes(exp_dir: Path, slopes_doc: dict[str, Any]) -> None:
    _check_outputs(exp_dir / "slopes", slopes_doc, "slopes")
    res = slopes_doc["results"]
    assert set(res["by_angle"]) == {"-20", "-10", "0", "10", "20"}
    for m, _ in slopes.METRICS:
        fit = res["fits"][m]
        assert len(fit["coefficients"]) == slopes.FIT_DEGREE + 1, m
        assert fit["n"] == len(res["per_run"]) - len(res["excluded_fallen"])
    for run in res["per_run"].values():
        assert run["cells"] > 0 and math.isfinite(run["cot"]) and run["giim"] > 0, run
    for c in res["claims"].values():
        assert c["holds"] in (True, False, None) and c["text"]


def test_lunar_routes(exp_dir: Path, lunar_doc: dict[str, Any]) -> None:
    _check_outputs(exp_dir / "lunar", lunar_doc, "lunar-routes")
    res = lunar_doc["results"]
    assert res["slip_totals_match_counters"]
    for rid, run in res["per_run"].items():
        assert set(run["policies"]) == {"stride", "stance"}
        counters = lunar_doc["runs"][rid]["counters"]
        for policy, p in run["policies"].items():
            assert p["slip_total"] == counters[policy]["slip_events"], (rid, policy)
            assert p["cells"] > 0 and p["giim"] > 0 and p["giam"] > 0
        assert math.isfinite(run["elevation_rmse_m"]) and run["elevation_rmse_m"] < 0.1
        # GIAM = |a_GIA| sin(GIIM) per sample: the implied magnitude is about lunar g
        assert 1.0 < run["gia_samples"]["a_median_mps2"] < 2.5
    for policy in ("stride", "stance"):
        assert set(res["table"][policy]) == {"direct", "via-a"}
        assert set(res["ranking"][policy]) == {k for k, _, _ in lunar_routes.METRICS}


def test_a_routes_metrics_do_not_depend_on_the_other_scouts(exp_dir: Path, lunar_doc: dict[str, Any]) -> None:
    opts = _opts(exp_dir / "lunar-alone")
    design = lunar_routes.Design.for_options(opts)
    alone = lunar_routes.run(opts, lunar_routes.Design(design.terrain_seeds, ("direct",), design.duration_s))
    assert alone["ran_now"] == ["lunar0-direct"]
    assert json.dumps(alone["results"]["per_run"]["lunar0-direct"]["policies"]) == \
        json.dumps(lunar_doc["results"]["per_run"]["lunar0-direct"]["policies"])


def test_drift(exp_dir: Path, drift_doc: dict[str, Any]) -> None:
    _check_outputs(exp_dir / "drift", drift_doc, "drift")
    res = drift_doc["results"]
    for preset, v in res["by_preset"].items():
        assert v["rmse_m"]["n"] == 1 and 0 < v["rmse_m"]["mean"] < 0.1, preset
        assert v["bins"] and all(b["s_hi_m"] > b["s_lo_m"] for b in v["bins"])
    team = res["team_vs_one"]["0"]
    assert team["common_cells"] > 0 and math.isfinite(team["team_rmse_m"]) and math.isfinite(team["single_rmse_m"])


def test_transfer_reuses_the_fresh_runs(exp_dir: Path, transfer_doc: dict[str, Any]) -> None:
    _check_outputs(exp_dir / "transfer", transfer_doc, "transfer")
    assert sorted(transfer_doc["ran_now"]) == ["map0-direct", "map0-via-a"]
    res = transfer_doc["results"]
    assert res["mapping"] == "fixed-routes"
    routes = res["seeds"]["0"]["routes"]
    assert set(routes) == {"direct", "via-a"}
    for r in routes.values():
        assert len(r["pieces_predicted"]) == len(r["pieces_experienced"]) > 0
    for key, _, _ in transfer.METRICS:
        assert set(res["correlation"][key]) >= {"n", "pearson_r", "spearman_rho"}


def test_transfer_takes_a_team_folder(exp_dir: Path, transfer_doc: dict[str, Any]) -> None:
    """``--mapping-dir``: the team's grids from a run folder (the layout of ``sim-fleet explore``); the
    same grids give the same predictions, and no mapping lane is run."""
    team = exp_dir / "team"
    for rid in ("map0-direct", "map0-via-a"):
        (team / rid).mkdir(parents=True)
        shutil.copy(exp_dir / "transfer" / RUNS_DIR / rid / "grid.npz", team / rid / "grid.npz")
    scouts = [{"agent": "map0-direct", "sim_time_s": 6.0, "distance_m": 1.1, "fell": False},
              {"agent": "map0-via-a", "sim_time_s": 3.5, "distance_m": 0.6, "fell": True}]
    (team / "run_summary.json").write_text(json.dumps({"terrain": "lunar:0", "scouts": scouts}))
    out = exp_dir / "transfer-team"
    shutil.copytree(exp_dir / "lunar" / RUNS_DIR, out / RUNS_DIR)
    doc = transfer.run(ExperimentOptions(out=out, size="tiny", jobs=2, progress=False, mapping_dir=team))
    assert doc["ran_now"] == []
    assert doc["results"]["mapping"].startswith(transfer.EXPLORED)
    assert doc["results"]["mapping_team"] == scouts  # what the explored map stands on, falls included
    report = (out / "report.md").read_text()
    assert "The mapping team" in report and "| map0-via-a | 3.5 | 0.6 | yes |" in report
    ours, theirs = doc["results"]["seeds"]["0"], transfer_doc["results"]["seeds"]["0"]
    assert ours["fused_cells"] == theirs["fused_cells"]
    assert json.dumps(ours["routes"]["direct"]["pieces_predicted"]) == \
        json.dumps(theirs["routes"]["direct"]["pieces_predicted"])  # NaN pieces alike too
    (team / "run_summary.json").write_text(json.dumps({"terrain": "ramp:10"}))
    with pytest.raises(ValueError, match="not lunar"):
        transfer.run(ExperimentOptions(out=out, size="tiny", jobs=2, progress=False, mapping_dir=team))


def test_offset_route_keeps_its_distance() -> None:
    route = [(-8.0, -8.0), (-4.0, 6.0), (8.0, 8.0)]
    lane = transfer.offset_route(route, 0.3)
    from sim_fleet.experiments.cells import route_position

    _, d = route_position(route, np.array([p[0] for p in lane]), np.array([p[1] for p in lane]))
    assert np.allclose(d[[0, 2]], 0.3) and 0.25 < d[1] < 0.35  # the corner moves along the bisector


# ---- statistics (analytic cases) --------------------------------------------------------------------


def test_summarize_t_interval() -> None:
    s = summarize([1.0, 2.0, 3.0, float("nan")])
    assert s["n"] == 3 and s["missing"] == 1 and s["mean"] == 2.0 and s["sd"] == 1.0
    half = 4.302652729911275 / math.sqrt(3)  # t(0.975, 2)
    assert s["ci95"] == pytest.approx([2.0 - half, 2.0 + half])
    assert math.isnan(summarize([5.0])["ci95"][0])


def test_polyfit_recovers_a_quartic() -> None:
    x = np.linspace(-20, 20, 9)
    coef = [1e-4, -2e-3, 0.01, 0.1, 1.0]
    fit = polyfit(x, np.polyval(coef, x), 4)
    assert fit["coefficients"] == pytest.approx(coef, rel=1e-6, abs=1e-9)
    assert fit["r2"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="more than 4 distinct"):
        polyfit([0, 1, 2, 3], [0, 1, 2, 3], 4)


def test_rank_agreement() -> None:
    assert ranks_ascending([3.0, 1.0, 2.0]) == [3, 1, 2]
    assert kendall_w(np.array([[1, 2, 3], [1, 2, 3]])) == pytest.approx(1.0)
    assert kendall_w(np.array([[1, 2, 3], [3, 2, 1]])) == pytest.approx(0.0)


def test_line_log_prints_plain_progress_lines() -> None:
    """Output that is not a terminal (a log file) gets one line per run started and finished, and one per
    running run at most every ``every_s`` (a rich bar would print nothing there until the end)."""
    import io

    from sim_fleet.experiments.runs import LineLog

    out = io.StringIO()
    log = LineLog("ramps (runs)", total=3, already=1, every_s=0.0, out=out)
    log.running("ramp5-run1", 0.0, 80.0)
    log.running("ramp5-run1", 40.0, 80.0)
    log.finished("ramp5-run1", failed=False)
    log.finished("ramp10-run1", failed=True)
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and all(line.split(" ", 1)[1].startswith("ramps (runs): ") for line in lines)
    assert "ramp5-run1 started (1/3 runs done)" in lines[0]
    assert "at 40/80 sim s" in lines[1]
    assert "finished" in lines[2] and "(2/3 runs done)" in lines[2]
    assert "ramp10-run1 FAILED" in lines[3] and "(3/3 runs done)" in lines[3]
    quiet = io.StringIO()
    slow = LineLog("x", total=1, already=0, every_s=3600.0, out=quiet)
    slow.running("r", 0.0, 10.0)
    slow.running("r", 5.0, 10.0)
    assert len(quiet.getvalue().splitlines()) == 1  # no second line within the hour


def test_mean_ci_n_shows_the_interval_and_the_runs() -> None:
    from sim_fleet.experiments.output import mean_ci_n

    half = 4.302652729911275 / math.sqrt(3)  # t(0.975, 2)
    assert mean_ci_n(summarize([1.0, 2.0, 3.0])) == f"2 [{2 - half:.3g}, {2 + half:.3g}] (n=3)"
    assert mean_ci_n(summarize([5.0])) == "5 (n=1)"  # one run: no interval
    assert mean_ci_n(summarize([float("nan")])) == "-"


def test_report_table_escapes_pipes_in_cells() -> None:
    """``|slope|`` or ``|a|`` inside a cell must not add columns to the markdown table."""
    from sim_fleet.experiments.output import Report

    rep = Report("t")
    rep.table(["claim", "GIAM if |a| = g"], [["at |slope| = 20°", 1.5]])
    header, _, row = rep.lines[:3]
    assert header == "| claim | GIAM if \\|a\\| = g |"
    assert row == "| at \\|slope\\| = 20° | 1.5 |"
    assert all(line.replace("\\|", "").count("|") == 3 for line in (header, row))


def test_a_stuck_scout_counts_as_a_walk_only_where_the_design_cuts_walks_short() -> None:
    full = lunar_routes.Design((0,), ("direct",), 200.0, walks_whole_routes=True)
    cut = lunar_routes.Design((0,), ("direct",), 6.0)
    arrived = {"fell": False, "reached_goal": True}
    stuck = {"fell": False, "reached_goal": False}
    fell = {"fell": True, "reached_goal": False}
    assert lunar_routes.walked_route(arrived, full) and lunar_routes.walked_route(arrived, cut)
    assert not lunar_routes.walked_route(stuck, full) and lunar_routes.walked_route(stuck, cut)
    assert not lunar_routes.walked_route(fell, full) and not lunar_routes.walked_route(fell, cut)
    full_opts = ExperimentOptions(out=Path("unused"), size="full", jobs=1, progress=False)
    assert lunar_routes.Design.for_options(full_opts).walks_whole_routes
    assert not lunar_routes.Design.for_options(_opts(Path("unused"))).walks_whole_routes
