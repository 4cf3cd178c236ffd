"""Hash the trajectories and metrics of a fixed set of reference runs.

A refactor that must not change behaviour prints the same hashes before and after::

    python tools/reference_runs.py            # one line per run: name, hash
    python tools/reference_runs.py --save F   # also write the hashes as JSON to F
    python tools/reference_runs.py --check F  # exit 1 if any hash differs from F

The hash covers every array of ``trajectory.npz`` (bit for bit) and ``metrics.json``
without its wall-clock entries (step times, wall time), which change from run to run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from refgov.simulation import RunConfig, run

ROBUST = "inertia=0.7:1.3,payload=0:1,noise_q=5e-4"

RUNS: dict[str, dict[str, Any]] = {
    "paper": {"scenario": "governor-constrained"},
    "unconstrained": {"scenario": "governor-unconstrained"},
    "point": {"scenario": "governor-constrained", "prediction": "point"},
    "elbow-swing": {
        "scenario": "governor-constrained",
        "target_rad": (0.49, 3.248),
        "initial_rad": (0.655, -2.601),
    },
    "robust-nominal": {"scenario": "governor-constrained", "robust": ROBUST},
    "robust-light": {
        "scenario": "governor-constrained",
        "robust": ROBUST,
        "plant_inertia_scale": 0.7,
    },
    "robust-heavy": {
        "scenario": "governor-constrained",
        "robust": ROBUST,
        "plant_inertia_scale": 1.3,
        "payload_kg": 1.0,
        "noise_q_rad": 5e-4,
        "seed": 3,
    },
    "ur5e": {
        "scenario": "governor-constrained",
        "model": "ur5e",
        "keyframe": "home",
        "target_rad": (2.0, -3.0, 0.5, -1.571, -1.571, 0.0),
        "duration_s": 3.0,
    },
    "panda": {
        "scenario": "governor-constrained",
        "model": "panda",
        "keyframe": "home",
        "target_rad": (2.5, 1.5, 0.0, -1.0, 0.0, 1.571, -0.785),
        "duration_s": 3.0,
    },
}

WALL_CLOCK = ("_ms", "wall_s", "realtime")


def _strip(value: Any) -> Any:
    """``value`` without the entries whose name marks a wall-clock measurement."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if not any(w in k for w in WALL_CLOCK)}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def run_hash(fields: dict[str, Any]) -> str:
    """sha256 of the run's arrays and its metrics (wall-clock entries left out)."""
    result = run(RunConfig(**fields))
    digest = hashlib.sha256()
    for name, array in sorted(result.arrays().items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    metrics = json.dumps(_strip(result.metrics), sort_keys=True, default=str)
    digest.update(metrics.encode())
    return digest.hexdigest()[:16]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="write the hashes to this JSON file")
    parser.add_argument("--check", type=Path, help="compare with the hashes in this file")
    parser.add_argument("--only", nargs="*", help="run only these names")
    args = parser.parse_args(argv)
    names = args.only or list(RUNS)
    hashes = {}
    for name in names:
        hashes[name] = run_hash(RUNS[name])
        print(f"{name:16s} {hashes[name]}", flush=True)
    if args.save:
        args.save.write_text(json.dumps(hashes, indent=1) + "\n")
    if args.check:
        expected = json.loads(args.check.read_text())
        bad = [k for k in names if expected.get(k) != hashes[k]]
        if bad:
            print(f"changed: {', '.join(bad)}", file=sys.stderr)
            return 1
        print("all hashes as saved")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
