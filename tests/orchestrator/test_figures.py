"""The figures (issue 15): what they show, read through matplotlib's objects, how they are named and
written; `cmgsim reference SCENARIO` written like a run, and `cmgsim compare`."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator import plots
from orchestrator.monolithic import compare_results, reference_scenario
from orchestrator.results import column
from orchestrator.run import run_scenario
from support import SCEN, cmgsim


@pytest.fixture
def drawn(monkeypatch):
    """The figures drawn, not written: [(figure, path)]."""
    figures = []

    def keep(fig, out, fmt=None):
        figures.append((fig, plots.FigureFormat.of(fmt).path(out)))
        return plots.FigureFormat.of(fmt).path(out)
    monkeypatch.setattr(plots, "save_figure", keep)
    yield figures


def labels(ax) -> list[str]:
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


def test_an_open_loop_figure_says_what_each_line_is_and_draws_what_the_gimbals_did(fmu_dir, tmp_path, drawn):
    res = run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path, fmu_dir=fmu_dir, compare_reference=False)
    (fig, path), = drawn
    assert path == tmp_path / "unfinished" / "sim1_constant_torque_scaled_null_motion.png"    # drawn there,
    assert res.summary["figures"] == [str(tmp_path / path.name)]                            # and moved
    title = " ".join(fig._suptitle.get_text().split())     # the title wraps to the figure width
    assert "sim1_constant_torque" in title and "law 4 scaled_null_motion (C = 1.25, p = 1.5)" in title
    assert "co-simulation, gauss-seidel, step 0.005 s" in title
    angle, rate, torque, momentum = fig.axes[:4]
    assert labels(angle) == ["σ1", "σ2", "σ3", "σ4"] and labels(rate) == ["σ1", "σ2", "σ3", "σ4"]
    assert "Δσ/Δt" in rate.get_ylabel()
    assert rate.get_legend().get_title().get_text() == \
        "line: mean over 0.02 s (4 steps); shaded: range over its single steps"
    assert labels(momentum) == ["|h| (grey, beneath)", "h1", "h2", "h3", "m (right axis)"]
    twin = fig.axes[4]
    assert twin.get_ylabel().startswith("manipulability m") and twin.get_shared_x_axes().joined(twin, momentum)
    assert [ln.get_label() for ln in twin.get_lines()] == ["m (right axis)"]
    assert "requested τ1" in labels(torque) and "delivered Δh1/Δt" in labels(torque)
    # gimbal 1's line is its angle's change over 4 steps; its band spans its changes over single steps
    t, sigma1 = res.data[:, 0], column(res.columns, res.data, "cmg.gimbal_angle[1]")
    thick, band = rate.get_lines()[0], rate.collections[0]
    assert np.allclose(thick.get_ydata(), (sigma1[4:] - sigma1[:-4]) / (t[4:] - t[:-4]), rtol=1e-12, atol=1e-12)
    assert np.allclose(thick.get_xdata(), (t[4:] + t[:-4]) / 2)
    per_step = np.diff(sigma1) / np.diff(t)
    edge = band.get_paths()[0].vertices[:, 1]
    assert np.isclose(edge.max(), per_step.max()) and np.isclose(edge.min(), per_step.min())
    # after saturation the law's own output chatters at rad/s while the angle moves by much less per step
    after = t > 3.5
    law_rate = column(res.columns, res.data, "steering.gimbal_rate_cmd[1]")[after]
    assert np.max(np.abs(thick.get_ydata()[after[2:-2]])) < 0.1 * np.max(np.abs(law_rate))


def test_a_closed_loop_figure_has_legends_and_marks_a_gimbal_failure(fmu_dir, tmp_path, drawn):
    run_scenario(SCEN / "cmg_failure.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=8.0)
    (fig, path), = drawn
    assert path.name == "cmg_failure_scaled_null_motion.png"
    axs = fig.axes
    assert labels(axs[0])[:4] == ["β0", "β1", "β2", "β3"]
    assert labels(axs[1]) == ["ω1", "ω2", "ω3"]
    assert labels(axs[2]) == labels(axs[3]) == ["σ1", "σ2", "σ3", "σ4"]
    assert "gimbal 2 fails, t = 5 s" in labels(axs[0])
    for ax in axs[:10]:         # the ten panels (the eleventh axis: m's)
        assert any(list(ln.get_xdata()) == [5.0, 5.0] for ln in ax.get_lines()), ax.get_ylabel()


def laid_out(fig):
    """fig laid out and drawn as save_figure writes it (tight layout, on an Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.canvas.draw()
    return fig


def inside(box, points) -> np.ndarray:
    """Which display points lie in a box (a matplotlib Bbox)."""
    return ((points[:, 0] >= box.x0) & (points[:, 0] <= box.x1) & (points[:, 1] >= box.y0)
            & (points[:, 1] <= box.y1))


def covered_points(fig) -> list[str]:
    """The data points of the figure's lines (any axes) that a legend box covers, as text."""
    found = []
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    boxes = [leg.get_window_extent() for leg in legends]
    for ax in fig.axes:
        for line in ax.get_lines():
            xy = np.column_stack([line.get_xdata(), line.get_ydata()]).astype(float)
            xy = xy[np.all(np.isfinite(xy), axis=1)]
            if not len(xy):
                continue
            shown = ax.transData.transform(xy)
            inside_axes = inside(ax.get_window_extent(), shown)   # what the axes shows, not clipped
            for box, legend in zip(boxes, legends):
                hit = inside(box, shown) & inside_axes
                if hit.any():
                    found.append(f"{line.get_label()!r} ({ax.get_ylabel()}) under the legend of "
                                 f"{legend.axes.get_ylabel()!r}: {int(hit.sum())} points")
    return found


CLOSED = ("tracking.toml", "rest_to_rest.toml", "pyramid6_slew.toml")


@pytest.mark.parametrize("scenario,stop", [("sim1_constant_torque.toml", 4.0), *((s, 6.0) for s in CLOSED)])
def test_no_legend_covers_data_and_the_torque_axes_span_the_runs_torque(fmu_dir, tmp_path, drawn, scenario, stop):
    res = run_scenario(SCEN / scenario, [], tmp_path, fmu_dir=fmu_dir, stop_time=stop, compare_reference=False)
    (fig, _), = drawn
    assert covered_points(laid_out(fig)) == []
    # rounding noise (a torque axis the request leaves at 0) does not fill a panel
    peak = np.max(np.abs(column(res.columns, res.data, "steering.torque_cmd")))
    torque_axes = [ax for ax in fig.axes if ax.get_ylabel().startswith("torque")]
    assert len(torque_axes) == (1 if scenario.startswith("sim1") else 3)
    for ax in torque_axes:
        lo, hi = ax.get_ylim()
        assert hi - lo >= plots.MIN_SPAN * peak * (1 - 1e-12), (ax.get_ylabel(), lo, hi, peak)


def test_a_tracking_figure_shows_the_commanded_target_and_the_attitude_error(fmu_dir, tmp_path, drawn):
    res = run_scenario(SCEN / "tracking.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=6.0,
                       compare_reference=False)
    (fig, _), = drawn
    beta = fig.axes[0]
    assert labels(beta)[4:] == [f"β{i} commanded" for i in range(4)]
    commanded = [ln for ln in beta.get_lines() if ln.get_label() == "β3 commanded"][0]
    assert np.array_equal(commanded.get_ydata(), column(res.columns, res.data, "spacecraft.q_target_cmd[4]"))
    error, = [ax for ax in fig.axes if ax.get_ylabel() == "attitude error (rad)"]
    assert np.array_equal(error.get_lines()[0].get_ydata(), column(res.columns, res.data, "spacecraft.att_error"))


def test_a_title_names_the_array_and_wraps_between_parameters_only(fmu_dir, tmp_path, drawn):
    from cmgphysics.kinematics import GEOMETRIES
    run_scenario(SCEN / "pyramid6_slew.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=0.1, compare_reference=False)
    (fig, _), = drawn
    text = fig._suptitle.get_text()
    assert f"pyramid6_slew: the {GEOMETRIES['pyramid6'].name}, law 8 dsea (" in " ".join(text.split())
    first = text.split("\nco-simulation")[0]
    assert "\n" in first                                   # long enough to wrap (DSEA reads seven parameters)
    for line in first.split("\n"):                         # and every "name = value" whole on its line
        assert not re.search(r"=\s*$|^\s*=", line), text


def test_a_figure_is_named_by_the_law_and_every_set_so_runs_never_share_a_file(fmu_dir, tmp_path, drawn):
    names = set()
    for k, over in enumerate([[], [("steering.law", 0)], [("steering.law", "pseudoinverse")],
                              [("steering.law", 0), ("steering.rate_norm_max", 2.5)]]):
        res = run_scenario(SCEN / "sim1_constant_torque.toml", over, tmp_path / str(k), fmu_dir=fmu_dir,
                           stop_time=0.1, compare_reference=False)
        names.add(Path(res.summary["figures"][0]).name)
        title = " ".join(drawn[-1][0]._suptitle.get_text().split())
        assert all(f"--set {key}={value}" in title for key, value in over)
    assert names == {"sim1_constant_torque_scaled_null_motion.png", "sim1_constant_torque_pseudoinverse.png",
                     "sim1_constant_torque_pseudoinverse_steering.rate_norm_max=2.5.png"}


def test_the_envelope_figure_explains_its_colours(tmp_path, drawn):
    from cmgphysics.kinematics import DEFAULT_GEOMETRY
    plots.envelope_figure(DEFAULT_GEOMETRY.array(1.0, None), tmp_path / "env.png", n_dir=181)
    (fig, _), = drawn
    ax = fig.axes[0]
    assert labels(ax) == ["internal: eps_i split 2 : 2", "internal: eps_i split 3 : 1",
                          "saturation surface: all eps_i equal (4 : 0)",
                          "envelope: the farthest momentum on each ray (envelope.radial_extent)"]
    assert "each dot" in ax.get_title()


@pytest.mark.parametrize("fmt,magic", [("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_format_writes_the_figure_in_that_format(tmp_path, fmt, magic):
    r = cmgsim("singularity", "envelope", "--out", tmp_path / "env.png", "--format", fmt)
    assert r.returncode == 0, r.stderr
    out = tmp_path / f"env.{fmt}"
    assert r.stdout.strip() == f"wrote {out}" and out.read_bytes().startswith(magic)
    assert not (tmp_path / "env.png").exists()


def png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_dpi_sets_the_resolution_and_a_bad_one_is_refused(tmp_path):
    for dpi in (100, 300):
        r = cmgsim("singularity", "envelope", "--out", tmp_path / f"env{dpi}.png", "--dpi", dpi)
        assert r.returncode == 0, r.stderr
    (w1, h1), (w3, h3) = png_size(tmp_path / "env100.png"), png_size(tmp_path / "env300.png")
    assert (w3, h3) == pytest.approx((3 * w1, 3 * h1), abs=3)
    r = cmgsim("singularity", "envelope", "--out", tmp_path / "x.png", "--dpi", "0")
    assert r.returncode == 2 and "--dpi: expected a positive whole number, got '0'" in r.stderr


def test_reference_of_a_scenario_is_written_like_a_run_and_compares_with_one(fmu_dir, tmp_path):
    run = run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path / "run", fmu_dir=fmu_dir, figures=False)
    r = cmgsim("reference", "sim1", "--fmus", fmu_dir, "--out", tmp_path / "ref", "--format", "svg")
    assert r.returncode == 0, r.stderr
    ref = json.loads((tmp_path / "ref" / "summary.json").read_text())
    assert ref["master"] == "monolithic" and ref["reference_dt"] == pytest.approx(1e-3)
    assert ref["figures"] == [str(tmp_path / "ref" / "sim1_constant_torque_scaled_null_motion.svg")]
    assert set(run.summary) - set(ref) == {"reference"}         # the same summary, without a reference of its own
    assert ref["parameters"] == run.summary["parameters"]       # every parameter, as the FMUs applied them
    header = (tmp_path / "ref" / "result.csv").read_text().splitlines()[0].split(",")
    # every input and output the run recorded, under the same name and in the same order
    assert [c for c in header if c in run.columns] == [c for c in run.columns if not c.startswith("applied:")]
    assert ref["steps"] == run.summary["steps"] == 800
    diff = {name: d for name, d, _ in compare_results(tmp_path / "run", tmp_path / "ref")}
    # the run's own comparison with its reference, from the two files
    assert max(diff[f"cmg.gimbal_angle[{i}]"] for i in range(1, 5)) == \
        pytest.approx(run.summary["reference"]["gimbal_angle_max_rad"], rel=1e-12)
    assert diff["steering.torque_cmd[1]"] == 0.0 and diff["cmg.failed[2]"] == 0.0
    r = cmgsim("compare", tmp_path / "run", tmp_path / "ref")
    assert r.returncode == 0 and "cmg.gimbal_angle[1]" in r.stdout, r.stderr


def test_reference_of_a_closed_loop_scenario_matches_its_run(fmu_dir, tmp_path):
    over = [("steering.law", 0)]
    run = run_scenario(SCEN / "rest_to_rest.toml", over, tmp_path / "run", fmu_dir=fmu_dir, stop_time=3.0,
                       figures=False)
    ref = reference_scenario(SCEN / "rest_to_rest.toml", over, tmp_path / "ref", fmu_dir, stop_time=3.0,
                             figures=False, rebuild=False)
    assert ref.summary["parameters"]["steering.law"] == 0 and len(ref.data) == len(run.data) == 301
    diff = {name: d for name, d, _ in compare_results(tmp_path / "run", tmp_path / "ref")}
    assert max(diff[f"cmg.gimbal_angle[{i}]"] for i in range(1, 5)) == \
        pytest.approx(run.summary["reference"]["gimbal_angle_max_rad"], rel=1e-12)
    assert {"spacecraft.q[1]", "spacecraft.omega[3]", "spacecraft.att_error"} <= set(diff)


def test_reference_refuses_a_scenario_it_cannot_model_and_compare_rows_at_other_times(fmu_dir, tmp_path):
    r = cmgsim("reference", SCEN / "cmg_failure.toml", "--fmus", fmu_dir, "--out", tmp_path / "f")
    assert r.returncode == 2 and r.stderr.strip() == (
        f"cmgsim: error: {SCEN / 'cmg_failure.toml'}: no monolithic reference: gimbal failures are not part "
        "of the monolithic reference"), r.stderr
    assert not (tmp_path / "f").exists()
    for k, step in enumerate((0.005, 0.01)):
        reference_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path / str(k), fmu_dir, step=step,
                           stop_time=0.1, figures=False, rebuild=False)
    r = cmgsim("compare", tmp_path / "0", tmp_path / "1")
    assert r.returncode == 2 and "rows are at different times (21 and 11 rows)" in r.stderr, r.stderr


def test_a_run_writes_its_figure_in_the_format_it_was_given_and_its_checkpoint_keeps_it(fmu_dir, tmp_path):
    from orchestrator.run import Interrupted
    steps = iter(range(100))
    with pytest.raises(Interrupted):        # stopped after 30 steps, with a checkpoint
        run_scenario(SCEN / "sim1_constant_torque.toml", [], tmp_path, fmu_dir=fmu_dir, stop_time=0.2,
                     figures={"format": "pdf", "dpi": 120}, checkpoint_every=0.1,
                     stop=lambda: "a test" if next(steps) >= 30 else None)
    plan = json.loads((tmp_path / "unfinished" / "checkpoint.json").read_text())["plan"]
    r = cmgsim("resume", tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    figure = tmp_path / "sim1_constant_torque_scaled_null_motion.pdf"
    assert s["figures"] == [str(figure)] and figure.read_bytes().startswith(b"%PDF")
    assert not list(tmp_path.glob("*.png"))
    assert plan["figures"] == {"format": "pdf", "dpi": 120}


def test_a_sweeps_figures_count_in_whole_runs_and_keep_their_labels_off_the_data(tmp_path, drawn):
    from cmgphysics.thresholds import GOAL_T_ERR
    from orchestrator.report import error_time_figure, min_m_figure
    rows = [{"law": law, "outcome": "ok", "min_m_rel": m, "time_err_to_95": t}
            for law, m, t in ((0, 0.02, 0.1), (0, 0.3, 0.9), (8, 0.5, 0.0), (8, 0.6, 0.2), (8, 0.61, 1.5))]
    min_m_figure(rows, tmp_path / "min_m.png")
    error_time_figure(rows, tmp_path / "error_time.png")
    (hist, _), (cdf, _) = drawn
    for fig in (hist, cdf):
        assert covered_points(laid_out(fig)) == []
    for ax in hist.axes:
        if ax.get_visible():
            ticks = ax.get_yticks()
            assert len(ticks) >= 2 and np.all(ticks == np.round(ticks)), (ax.get_ylabel(), ticks)
    assert f"the goal's bound: {GOAL_T_ERR:g} s" in labels(cdf.axes[0])       # named in the legend, not over it
    assert not cdf.axes[0].texts


DOC_FIGURES = sorted(p for p in (SCEN.parent / "docs" / "figures").glob("*.png")
                     if any(p.stem.startswith(s.stem + "_") for s in SCEN.glob("*.toml"))
                     and p.stem.split("_")[-1] in ("motion", "pseudoinverse", "dsea"))


@pytest.mark.parametrize("figure", DOC_FIGURES, ids=[p.stem for p in DOC_FIGURES])
def test_a_run_figure_in_the_docs_has_the_layout_a_run_draws_today(fmu_dir, tmp_path, figure):
    """A figure of a shipped scenario's run in docs/figures is as large as the one a run writes now (the
    panels and their legends); regenerate it with the command docs/thesis_results.md gives."""
    from cmgphysics.steering import LAW_NAMES
    scenario = next(s for s in SCEN.glob("*.toml") if figure.stem.startswith(s.stem + "_"))
    law = figure.stem[len(scenario.stem) + 1:]
    res = run_scenario(scenario, [("steering.law", LAW_NAMES[law])], tmp_path, fmu_dir=fmu_dir, stop_time=0.1,
                       compare_reference=False)
    assert png_size(figure) == png_size(Path(res.summary["figures"][0])), f"{figure.name} is stale"
