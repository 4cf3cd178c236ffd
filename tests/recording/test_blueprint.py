"""The default layout of recording.rrd (refgov.recording.blueprint), read back from the file
with rerun's own reader: every view's query finds logged entities, the fallback log says
when there was none (and the fallback markers are queried only when they exist), legends
stay off the data and are few, plots open on the transient with value ranges from their
data, many joints fit without tabs (seven joints: two grids of small plots and their key
cells), the 3D labels stand apart and the scenario text states the plant and the
uncertainty set. Checked on a paper run, a Panda run and a robust run written by
``save``."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from helpers.rrd import first_temporal, rrd_entities, rrd_matching, rrd_views
from refgov.recording import GovernorTrace, RecordingData, write_recording
from refgov.recording.blueprint import build_blueprint, build_layout
from refgov.recording.recorder import LABEL_SHARE
from refgov.recording.style import COLOR_ACTUAL, joint_color
from refgov.recording.validation import validate
from refgov.rundir import recording_data, run_settings
from refgov.simulation import RunConfig

INDEPENDENT, LINKED = 1, 2  # rerun's LinkAxis codes, as stored in the blueprint


@pytest.fixture(scope="module")
def recordings(saved):
    """The paper's step, the Panda's default motion and the robust governor under noise,
    1 s each, written by ``save`` (``helpers.runs.SAVED``)."""
    return {name: saved(name) for name in ("paper", "panda", "robust")}


def _rows(path: Path, entity: str, component: str) -> list[tuple[float | None, object]]:
    """(time s or None for static, value) of every row of ``component`` at ``entity``."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        values = batch.column(component).to_pylist()
        if chunk.is_static:
            rows += [(None, value) for value in values]
        else:
            times = batch.column("time").cast(pa.int64()).to_pylist()
            rows += [(ns * 1e-9, value) for ns, value in zip(times, values, strict=True)]
    return rows


def _static(path: Path, entity: str, component: str) -> object:
    ((_, value),) = [row for row in _rows(path, entity, component) if row[0] is None]
    return value


def _joint_plots(views: list[dict]) -> list[dict]:
    return [v for v in views if v["origin"].startswith(("/joints/", "/torques/"))]


@pytest.mark.parametrize("which", ["paper", "panda", "robust"])
def test_every_view_finds_logged_entities(recordings, which) -> None:
    """Each view's origin and each of its query rules select at least one entity of the
    file, by rerun's own entity-path filter (an inner '*' selects none)."""
    _, rrd = recordings[which]
    views = rrd_views(rrd)
    assert len(views) >= 12
    for view in views:
        assert rrd_matching(rrd, [f"+ {view['origin']}/**"]), (view["name"], view["origin"])
        for rule in view["queries"]:
            assert rrd_matching(rrd, [rule]), (view["name"], rule)


def test_the_nsl_view_shows_each_joints_gaps(recordings) -> None:
    result, rrd = recordings["paper"]
    (nsl,) = [v for v in rrd_views(rrd) if v["origin"] == "/governor/nsl"]
    expected = {
        f"/governor/nsl/{j}/{key}"
        for j in result.arm.joint_names
        for key in ("point_gap", "correction")
    }
    assert rrd_matching(rrd, nsl["queries"]) == expected


def test_no_fallback_is_said_in_the_time_based_log(recordings) -> None:
    """The log view shows a row at the run's first time saying that there was none
    (rerun's log view leaves static rows out), and its title says so."""
    result, rrd = recordings["paper"]
    assert result.metrics["governor"]["fallbacks"] == {}
    assert rrd_entities(rrd)["/governor/fallbacks/summary"] == {"static": 0, "temporal": 1}
    ((t, (text,)),) = _rows(rrd, "/governor/fallbacks/summary", "TextLog:text")
    assert t == pytest.approx(result.t[0]) and text.startswith("no fallback in this run")
    (log,) = [v for v in rrd_views(rrd) if v["class"] == "TextLog"]
    assert log["name"] == "fallbacks: none"
    assert rrd_matching(rrd, log["queries"]) == {"/governor/fallbacks/summary"}


def _legend_shown(view: dict) -> bool:
    return bool(view["properties"].get("PlotLegend", {}).get("PlotLegend:visible", [True])[0])


def _series_names(path: Path, entities: set[str]) -> set[str]:
    names = set()
    for entity in entities:
        for component in ("SeriesLines:names", "SeriesPoints:names"):
            for _, value in _rows(path, entity, component):
                names.update(value)
    return names


@pytest.mark.parametrize("which", ["paper", "panda", "robust"])
def test_legends_are_few_and_one_per_kind_of_plot(recordings, which) -> None:
    """A compact layout shows the first angle and the first torque plot's legend only;
    seven joints show none in their small plots (a key cell says the colours); no
    per-joint legend lists more than five entries (the robust torque plot's eight series
    share names: a band's two edges, both limits)."""
    result, rrd = recordings[which]
    plots = _joint_plots(rrd_views(rrd))
    shown = [v["origin"] for v in plots if _legend_shown(v)]
    first = result.arm.joint_names[0]
    if which == "panda":
        assert shown == []
        assert {"/keys/angles", "/keys/torques"} <= set(rrd_entities(rrd))
    else:
        assert sorted(shown) == [f"/joints/{first}", f"/torques/{first}"]
    for view in plots:
        names = _series_names(rrd, rrd_matching(rrd, view["queries"]))
        assert 3 <= len(names) <= 5, (view["name"], sorted(names))


@pytest.mark.parametrize("which", ["paper", "robust"])
def test_prediction_keys_name_each_curve_in_its_colour(recordings, which) -> None:
    """The key above each prediction plot names the curves in their colours, and what
    happened is drawn lighter than the prediction and opaque (not a darker faded line)."""
    result, rrd = recordings[which]
    for j, name in enumerate(result.arm.joint_names):
        labels = _static(rrd, f"/governor/prediction/frame/{name}/key", "Points2D:labels")
        colors = _static(rrd, f"/governor/prediction/frame/{name}/key", "Points2D:colors")
        predicted = _static(rrd, f"/governor/prediction/{name}", "LineStrips2D:colors")[0]
        actual = _static(rrd, f"/governor/prediction/{name}/actual", "LineStrips2D:colors")[0]
        key = dict(zip(labels, colors, strict=True))
        assert key["predicted"] == predicted and key["actual"] == actual
        assert ("set bounds" in key) == (which == "robust")
        rgba = [(c >> 24 & 255, c >> 16 & 255, c >> 8 & 255, c & 255) for c in (predicted, actual)]
        assert rgba[0][:3] == joint_color(j) and rgba[1] == (*COLOR_ACTUAL, 255)
        assert sum(rgba[1][:3]) > sum(rgba[0][:3])


@pytest.mark.parametrize("which", ["paper", "panda", "robust"])
def test_joint_plots_open_on_the_transient(recordings, which) -> None:
    """The per-joint plots open (unlinked) on a window that ends after every joint angle
    has settled within 2 % of its span of its final value and before the run ends; the
    tracking error and the governor's plots stay linked on the whole run."""
    result, rrd = recordings[which]
    views = rrd_views(rrd)
    ends = set()
    for view in _joint_plots(views):
        axis = view["properties"]["TimeAxis"]
        assert axis["TimeAxis:link"] == [INDEPENDENT], view["name"]
        (window,) = axis["TimeAxis:view_range"]
        assert window["start"] == 0
        ends.add(window["end"] * 1e-9)
    (end,) = ends
    assert end < result.t[-1]
    after = result.t > end / 1.5
    span = result.q.max(axis=0) - result.q.min(axis=0)
    assert np.all(np.abs(result.q[after] - result.q[-1]) <= 0.02 * span)
    for view in views:
        if view["class"] == "TimeSeries" and view not in _joint_plots(views):
            assert view["properties"]["TimeAxis"]["TimeAxis:link"] == [LINKED], view["name"]


@pytest.mark.parametrize("which", ["paper", "panda", "robust"])
def test_each_angle_plot_is_filled_by_its_motion(recordings, which) -> None:
    """Each angle plot's value range holds the joint's whole motion, which fills at
    least a third of it (a far limit stays off the plot, and the key or the title says
    so): the Panda's small plots showed only their '0' tick."""
    result, rrd = recordings[which]
    views = {v["origin"]: v for v in rrd_views(rrd)}
    for j, name in enumerate(result.arm.joint_names):
        ((lo, hi),) = views[f"/joints/{name}"]["properties"]["ScalarAxis"]["ScalarAxis:range"]
        q = result.q[:, j]
        assert lo <= q.min() and q.max() <= hi
        if np.ptp(q) > 0.05:
            assert np.ptp(q) >= (hi - lo) / 3, (name, lo, hi, np.ptp(q))
        off = [x for x in result.arm.joint_limits_rad[j] if not lo <= x <= hi]
        if off and which == "panda":  # small plots: the key cell names the joint
            assert name in _static(rrd, "/keys/angles", "TextDocument:text")[0].split("Off")[1]
        elif off:
            assert "off the plot" in views[f"/joints/{name}"]["name"]


def _containers(node, inside_tabs: bool = False):
    """(view, inside a Tabs container) for every view of a blueprint."""
    if isinstance(node, rrb.Blueprint):
        node = node.root_container
    if isinstance(node, rrb.View):
        yield node, inside_tabs
        return
    for child in node.contents:
        yield from _containers(child, inside_tabs or isinstance(node, rrb.Tabs))


def test_seven_joints_fit_without_tabs(recordings) -> None:
    """Every plot of the 7-DOF run is on screen: only the scenario text shares a tab
    (with the 3D arm)."""
    result, _ = recordings["panda"]
    layout = build_layout(validate(recording_data(result)))
    tabbed = [view for view, tabs in _containers(layout.blueprint) if tabs]
    assert sorted(type(view).__name__ for view in tabbed) == ["Spatial3DView", "TextDocumentView"]
    series = [
        view for view, _ in _containers(layout.blueprint) if isinstance(view, rrb.TimeSeriesView)
    ]
    assert len(series) == 2 * 7 + 1 + 2  # angles, torques, error; active rows, NSL


@pytest.mark.parametrize("which", ["paper", "panda"])
def test_3d_labels_stand_apart(recordings, which) -> None:
    """Two labelled chain points are never closer than LABEL_SHARE of the arm's length
    throughout the run (a closer point adds its name to the label before it)."""
    result, rrd = recordings[which]
    labels = _static(rrd, "/arm/joints", "Points3D:labels")
    rows = _rows(rrd, "/arm/joints", "Points3D:positions")
    frames = [np.asarray(p) for t, p in rows if t is not None]
    chain = result.arm.chain_points(result.q[:1])[0]
    length = np.linalg.norm(np.diff(chain, axis=0), axis=1).sum()
    named = [i for i, label in enumerate(labels) if label]
    assert len({labels[i] for i in named}) == len(named)
    positions = np.stack(frames)  # (F, P, 3)
    for a, b in itertools.pairwise(named):
        gap = np.linalg.norm(positions[:, a] - positions[:, b], axis=-1).max()
        assert gap > LABEL_SHARE * length, (labels[a], labels[b])
    if which == "panda":
        assert "joint5 · joint6 · joint7" in labels


def test_robust_scenario_states_the_set_and_the_plant(recordings) -> None:
    _, rrd = recordings["robust"]
    (text,) = _static(rrd, "/scenario", "TextDocument:text")
    assert "- plant: the controller's nominal model (inertia x1, no payload)" in text
    assert (
        "- uncertainty set (the governor keeps the limits for every plant in it): inertia x0.7 "
        "to x1.3, payload 0 to 1 kg, measurement noise 1 mrad, 10 mrad/s" in text
    )
    assert "- measurement noise on the governor's state: 1 mrad, 10 mrad/s" in text


def test_run_settings_name_a_varied_plant() -> None:
    lines = run_settings(RunConfig("governor-constrained", plant_inertia_scale=1.3, payload_kg=0.5))
    assert lines == (
        "plant: inertia x1.3, payload 0.5 kg, against the controller's nominal model "
        "(x1, no payload)",
    )


def _blueprint_views(node) -> list:
    """Every view of a blueprint, depth first."""
    if isinstance(node, rrb.Blueprint):
        node = node.root_container
    if isinstance(node, rrb.View):
        return [node]
    return [view for child in node.contents for view in _blueprint_views(child)]


def test_seven_joints_get_grids_without_legends_and_key_cells(panda_run):
    """Seven joints: two grids of small plots (angles, torques) whose legends are left
    out, each closed by a key cell of text; seven prediction plots and their key."""
    result, _ = panda_run
    v = validate(recording_data(result))
    views = _blueprint_views(build_blueprint(v))
    series = [view for view in views if isinstance(view, rrb.TimeSeriesView)]
    per_joint = [view for view in series if str(view.origin).startswith(("/joints/", "/torques/"))]
    assert len(per_joint) == 14
    shown = [
        view.properties["PlotLegend"].visible.as_arrow_array().to_pylist()[0] for view in per_joint
    ]
    assert shown == [False] * 14
    keys = sorted(str(view.origin) for view in views if isinstance(view, rrb.TextDocumentView))
    assert keys == ["/keys/angles", "/keys/predictions", "/keys/torques", "/scenario"]
    assert len([view for view in views if isinstance(view, rrb.Spatial2DView)]) == 7


def test_fallback_markers_are_queried_only_when_they_exist(paper_run, tmp_path):
    result, rrd = paper_run
    data = recording_data(result)
    gov = data.governor
    assert gov is not None and gov.fallback_t_s.size == 0
    (summary,) = first_temporal(rrd, "/governor/fallbacks/summary", "TextLog:text")
    assert summary.startswith("no fallback in this run")

    def queries(d: RecordingData) -> str:
        return " ".join(
            str(view.contents) for view in _blueprint_views(build_blueprint(validate(d)))
        )

    assert "fallback_marker" not in queries(data)
    with_fallback = dataclasses.replace(
        data,
        governor=GovernorTrace(
            **{
                **{f.name: getattr(gov, f.name) for f in dataclasses.fields(gov)},
                "fallback_t_s": np.array([0.3]),
                "fallback_kind": ["soft"],
            }
        ),
    )
    assert "fallback_marker" in queries(with_fallback)
    write_recording(tmp_path / "f.rrd", with_fallback)
    (text,) = first_temporal(tmp_path / "f.rrd", "/governor/fallbacks/summary", "TextLog:text")
    assert text.startswith("1 fallback in 20 governor updates (soft: 1)")
