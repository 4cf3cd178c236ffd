"""The rerun CLI and what an ``.rrd`` file holds, read back with rerun's own reader."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from refgov.recording.data import ACTIVE_KINDS, ACTIVE_SIDES


def rerun_exe() -> Path | None:
    """The ``rerun`` CLI of this environment, if installed."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file() and os.access(beside, os.X_OK):
        return beside
    found = shutil.which("rerun")
    return Path(found) if found else None


def run_rerun(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the rerun CLI (skips the test when it is missing)."""
    exe = rerun_exe()
    if exe is None:
        pytest.skip("rerun CLI not found next to sys.executable nor on PATH")
    # The rerun CLI records usage analytics unless `CI` is set; set it for the child only.
    env = dict(os.environ)
    env.setdefault("CI", "1")
    return subprocess.run(
        [str(exe), *args], capture_output=True, text=True, timeout=120, env=env, check=False
    )


# ------------------------------------------------------------ recording contents


def rrd_entities(path: Path) -> dict[str, dict[str, int]]:
    """Entity paths of the recording store in an .rrd file (without rerun's internal
    ``/__...`` paths), each with its number of ``static`` and ``temporal`` rows.

    Read back with rerun's own reader, so it checks what a viewer would find in the
    file, not how refgov's recorder is written.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, int]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.startswith("/__"):
            continue
        rows = out.setdefault(chunk.entity_path, {"static": 0, "temporal": 0})
        rows["static" if chunk.is_static else "temporal"] += chunk.num_rows
    return out


def rrd_scalars(path: Path, entity: str) -> tuple[list[float], list[float]]:
    """(times s, values) of the temporal ``Scalars`` rows logged at ``entity``."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    times: list[float] = []
    values: list[float] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        # the duration timeline in integer nanoseconds (timedelta would round to us)
        times += [ns * 1e-9 for ns in batch.column("time").cast(pa.int64()).to_pylist()]
        for (value,) in batch.column("Scalars:scalars").to_pylist():
            values.append(value)
    return times, values


PREDICTION_FRAME = "/governor/prediction/frame/"
"""Prefix of the prediction plot's static frame (axes, ticks, joint-limit lines)."""


def documented_entities(
    joints: list[str],
    *,
    governor: bool,
    fallback_kinds: set[str] | frozenset[str] = frozenset(),
    joint_limits: bool = True,
    torque_limits: bool = True,
    geom_kinds: set[str] | frozenset[str] = frozenset(),
    nsl: bool = False,
    robust: bool = False,
    active_rows: set[tuple[str, str, str]] | frozenset[tuple[str, str, str]] = frozenset(),
) -> set[str]:
    """The entity paths the README's run-directory contract promises in recording.rrd,
    apart from the family under ``governor/prediction/frame/`` (checked separately).

    ``joint_limits`` / ``torque_limits``: whether every joint has finite limits (an
    unlimited side has no limit line). ``geom_kinds``: the arm's drawn geom kinds
    (``arm/geoms/<kind>``, e.g. ``capsules``); ``nsl``: a governor run with MPC-NSL;
    ``robust``: a governor run with an uncertainty set (``RunConfig.robust``);
    ``active_rows``: the (joint, kind, side) whose active rows the trace splits out.
    """
    paths = {"/arm", "/arm/joints", "/scenario", "/keys/angles", "/keys/torques"}
    paths |= {f"/arm/geoms/{kind}" for kind in geom_kinds}
    for j in joints:
        paths |= {f"/joints/{j}/{leaf}" for leaf in ("q", "reference", "target")}
        if joint_limits:
            paths |= {f"/joints/{j}/limit_lo", f"/joints/{j}/limit_hi"}
        paths |= {f"/torques/{j}/commanded", f"/torques/{j}/applied"}
        if torque_limits:
            paths |= {f"/torques/{j}/limit_lo", f"/torques/{j}/limit_hi"}
        paths.add(f"/errors/{j}")
    if governor:
        paths |= {
            "/governor/active_constraints",
            "/governor/fallbacks/summary",
            "/keys/predictions",
        }
        paths |= {f"/governor/active_constraints/{j}/{k}_{s}" for j, k, s in active_rows}
        if nsl:
            paths |= {"/governor/nsl/segments", "/governor/nsl/simulated"}
            for j in joints:
                paths |= {
                    f"/governor/nsl/{j}/point_gap",
                    f"/governor/nsl/{j}/correction",
                    f"/governor/prediction/{j}/relinearized",
                }
        if robust:
            paths |= {
                "/governor/robust/inertia_estimate",
                "/governor/robust/payload_estimate_kg",
                "/governor/robust/members",
            }
            for j in joints:
                paths |= {
                    f"/governor/robust/{j}/{leaf}"
                    for leaf in ("torque_hi", "torque_lo", "torque_nominal_hi", "torque_nominal_lo")
                }
                paths |= {f"/governor/prediction/{j}/set_lo", f"/governor/prediction/{j}/set_hi"}
        for j in joints:
            paths |= {
                f"/governor/{j}/reference",
                f"/governor/prediction/{j}",
                f"/governor/prediction/{j}/actual",
            }
        if fallback_kinds:
            paths.add("/governor/fallbacks")
            paths |= {f"/governor/fallback_marker/{kind}" for kind in fallback_kinds}
    return paths


def check_documented_recording(
    path: Path,
    joints: list[str],
    *,
    governor: bool,
    fallback_kinds: set[str] | frozenset[str] = frozenset(),
    geom_kinds: set[str] | frozenset[str] = frozenset(),
    nsl: bool = False,
    robust: bool = False,
    active_rows: set[tuple[str, str, str]] | frozenset[tuple[str, str, str]] | None = None,
) -> dict[str, dict[str, int]]:
    """Assert that the .rrd file holds exactly the documented entities; returns them.

    Everything outside ``governor/prediction/frame/**`` must match the documented set
    exactly. That family must exist for a governor run, hold only static data (it is
    the plot's frame), and draw a joint-limit line for every joint.
    """
    found = rrd_entities(path)
    if active_rows is None:  # the split the recording holds, each of the documented form
        split = [p.split("/")[3:] for p in found if p.startswith("/governor/active_constraints/")]
        active_rows = {(j, *leaf.split("_")) for j, leaf in split}
        assert all(
            j in joints and k in ACTIVE_KINDS and s in ACTIVE_SIDES for j, k, s in active_rows
        ), sorted(active_rows)
    frame = {p for p in found if p.startswith(PREDICTION_FRAME)}
    expected = documented_entities(
        joints,
        governor=governor,
        fallback_kinds=fallback_kinds,
        geom_kinds=geom_kinds,
        nsl=nsl,
        robust=robust,
        active_rows=active_rows,
    )
    rest = set(found) - frame
    assert rest == expected, (
        f"missing {sorted(expected - rest)}, not documented {sorted(rest - expected)}"
    )
    if governor:
        assert frame, "governor/prediction/frame/** is missing"
        assert all(found[p]["temporal"] == 0 for p in frame), sorted(frame)
        for j in joints:
            assert any(j in p.removeprefix(PREDICTION_FRAME).split("/") for p in frame), (
                f"no joint-limit line for {j} in {sorted(frame)}"
            )
    else:
        assert not frame
    return found


# ------------------------------------------------------------ recording layout


def rrd_views(path: Path) -> list[dict[str, Any]]:
    """Every view of the blueprint stored in an .rrd file, read back with rerun's own
    reader: its ``class``, ``name``, ``origin`` and content ``queries`` (``$origin``
    substituted), and its ``properties`` (archetype name -> {component: value})."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (store,) = reader.blueprints()
    views: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=store):
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view":
            continue
        view = views.setdefault(parts[1], {"properties": {}})
        batch = chunk.to_record_batch()
        values = {
            name: batch.column(name).to_pylist()[-1] for name in batch.schema.names if ":" in name
        }
        if len(parts) == 2:
            view["class"] = values["ViewBlueprint:class_identifier"][0]
            view["name"] = values["ViewBlueprint:display_name"][0]
            view["origin"] = values["ViewBlueprint:space_origin"][0]
        else:
            view["properties"][parts[2]] = values
    out = []
    for view in views.values():
        contents = view["properties"].get("ViewContents", {}).get("ViewContents:query")
        queries = contents if contents is not None else ["$origin/**"]
        view["queries"] = [q.replace("$origin", view["origin"]) for q in queries]
        out.append(view)
    return out


def rrd_matching(path: Path, rules: list[str]) -> set[str]:
    """The entity paths of the recording (rerun's internal ``/__`` paths left out) that
    rerun's own entity-path filter selects with ``rules``."""
    from rerun.chunk import RrdReader

    chunks = RrdReader(path).store().stream().filter(content=rules)
    return {c.entity_path for c in chunks if not c.entity_path.startswith("/__")}


def temporal_rows(path: Path) -> dict[str, int]:
    """Number of temporal (non-static) rows per entity path in the recording store."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def first_static(path: Path, entity: str, component: str) -> Any:
    """The first static value of the column ending in ``component`` at ``entity``."""
    return _first_value(path, entity, component, static=True)


def first_temporal(path: Path, entity: str, component: str) -> Any:
    """The first temporal value of the column ending in ``component`` at ``entity``."""
    return _first_value(path, entity, component, static=False)


def _first_value(path: Path, entity: str, component: str, *, static: bool) -> Any:
    from rerun.chunk import RrdReader

    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static == static:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(component):
                    return batch.column(name).to_pylist()[0]
    raise KeyError(f"{entity} {component}")
