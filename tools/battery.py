"""Random motions: how often does the constrained governor pass a limit, and how long are
its steps? (The README's "Any motion, measured" and "Robust governor, measured".)

    python tools/battery.py N SEED [nsl|point] [--robust SET [--nominal]]

N motions drawn from SEED (same seed, same motions): starts uniform over the paper arm's
joint ranges, targets up to 0.3 rad beyond them, every fourth an elbow swing from one side
of its range (|q2| in [2.5, 2.9]) to the other; 4 s runs of ``governor-constrained``.
Prints each run that passes a limit (1e-6 N m, 1e-6 rad), ends more than 1 deg from its
admissible target, takes a fallback or reaches the refinement cap, then one summary line.

With ``--robust SET`` (the ``--robust`` text, e.g. ``inertia=0.7:1.3,payload=0:1,
noise_q=5e-4``) every plant is drawn from the set too: inertia scale and payload uniform
over it, every fifth a corner of it, encoder noise of the set's size on every other run
(seeded per run); the governor keeps its limits for the set, or with ``--nominal`` it is
the nominal governor on the same plants. A run whose arm still moves more than 1 deg
peak to peak over its last second counts as a limit cycle.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from refgov.arm import load_arm
from refgov.governor.uncertainty import UncertaintySet
from refgov.simulation import RunConfig, run


def motions(count: int, seed: int, limits: np.ndarray) -> list[tuple[tuple, tuple]]:
    """(initial, target) pairs as described in the module docstring."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        if k % 4 == 3:  # an elbow swing across most of its range
            side = rng.choice([-1, 1])
            initial = (rng.uniform(*limits[0]), side * rng.uniform(2.5, 2.9))
            target = (
                rng.uniform(limits[0, 0] - 0.3, limits[0, 1] + 0.3),
                -side * rng.uniform(2.5, 3.27),
            )
        else:
            initial = tuple(rng.uniform(limits[:, 0], limits[:, 1]))
            target = tuple(rng.uniform(limits[:, 0] - 0.3, limits[:, 1] + 0.3))
        out.append((tuple(map(float, initial)), tuple(map(float, target))))
    return out


def plants(count: int, seed: int, robust: UncertaintySet) -> list[dict]:
    """Plant fields of RunConfig for each run, drawn from ``robust`` (module docstring)."""
    rng = np.random.default_rng(seed + 1_000_003)
    corners = [(i, p) for i in robust.inertia for p in robust.payload_kg]
    out = []
    for k in range(count):
        if k % 5 == 4:
            inertia, payload = corners[(k // 5) % len(corners)]
        else:
            inertia, payload = rng.uniform(*robust.inertia), rng.uniform(*robust.payload_kg)
        noisy = k % 2 == 1
        out.append(
            {
                "plant_inertia_scale": float(inertia),
                "payload_kg": float(payload),
                "noise_q_rad": robust.noise_q_rad if noisy else 0.0,
                "noise_qd_rad_s": robust.noise_qd_rad_s if noisy else 0.0,
                "seed": k,
            }
        )
    return out


def main(argv: list[str]) -> int:
    usage = __doc__.strip().splitlines()[3].strip()
    robust, nominal = None, "--nominal" in argv
    argv = [a for a in argv if a != "--nominal"]
    if "--robust" in argv:
        i = argv.index("--robust")
        if i + 1 >= len(argv):
            print(usage, file=sys.stderr)
            return 2
        robust = UncertaintySet.parse(argv[i + 1])
        argv = argv[:i] + argv[i + 2 :]
    if len(argv) not in (2, 3) or (len(argv) == 3 and argv[2] not in ("nsl", "point")):
        print(usage, file=sys.stderr)
        return 2
    count, seed = int(argv[0]), int(argv[1])
    prediction = argv[2] if len(argv) == 3 else "nsl"
    arm = load_arm()
    start = time.perf_counter()
    rows = []
    cases = motions(count, seed, arm.joint_limits_rad)
    plant = plants(count, seed, robust) if robust is not None else [{}] * count
    for k, (initial, target) in enumerate(cases):
        config = RunConfig(
            "governor-constrained",
            target_rad=target,
            initial_rad=initial,
            duration_s=4.0,
            prediction=prediction,
            robust=None if nominal else robust,
            **plant[k],
        )
        result = run(config, arm)
        m = result.metrics
        gov = m["governor"]
        torque, joint = max(m["torque_violation_nm"]), max(m["joint_violation_rad"])
        error = max(abs(e) for e in m["final_admissible_error_rad"])
        last = result.q[result.t >= result.t[-1] - 1.0]
        swing = float((last.max(axis=0) - last.min(axis=0)).max())
        rows.append((torque, joint, error, gov["step_ms"]["max"], gov["step_ms"]["median"]))
        rows[-1] += (bool(gov["fallbacks"]), gov["refinement_cap_steps"], swing)
        bad = torque > 1e-6 or joint > 1e-6 or error > np.radians(1) or swing > np.radians(1)
        if bad or rows[-1][5] or rows[-1][6]:
            print(
                f"case {k}: initial {np.round(initial, 3).tolist()} target "
                f"{np.round(target, 3).tolist()} {plant[k] or ''}: torque over {torque:.3g} "
                f"N m, joint over {joint:.3g} rad, final error {error:.3g} rad, last-second "
                f"swing {swing:.3g} rad, fallbacks {gov['fallbacks']}, cap steps "
                f"{gov['refinement_cap_steps']}",
                flush=True,
            )
    a = np.asarray(rows, dtype=float)
    label = prediction if robust is None else f"{prediction} {'nominal' if nominal else 'robust'}"
    print(
        f"{label}: {count} motions (seed {seed}): torque limit passed in "
        f"{int((a[:, 0] > 1e-6).sum())} (worst {a[:, 0].max():.3g} N m), joint limit in "
        f"{int((a[:, 1] > 1e-6).sum())} (worst {a[:, 1].max():.3g} rad), not settled within "
        f"1 deg in {int((a[:, 2] > np.radians(1)).sum())}, limit cycles "
        f"{int((a[:, 7] > np.radians(1)).sum())}; runs with fallbacks "
        f"{int(a[:, 5].sum())}, cap steps {int(a[:, 6].sum())}; step median of medians "
        f"{np.median(a[:, 4]):.3f} ms, worst step {a[:, 3].max():.1f} ms; "
        f"{time.perf_counter() - start:.0f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
