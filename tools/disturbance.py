"""The paper's disturbance term v(k) (eq. 4) at several gains: the steady offset it is
meant to remove, and the stick-slip it adds. (The README's "Offset-free and stiction".)

    python tools/disturbance.py [SET]

Three cases, 8 s runs of ``governor-constrained`` (SET: a ``--robust`` uncertainty set
for the robust governor, e.g. ``inertia=0.7:1.3,payload=0:1,noise_q=5e-4``): the paper's
step, an arm at rest on its target, and the paper's step on a plant with inertia +30 %;
gains 0 (the default), 0.05, 0.2 and 1. Prints per case and gain the final error, the
stick-to-slip transitions after 2 s (a joint's speed rising through 1 mrad/s) and the
joint travel after 2 s.
"""

from __future__ import annotations

import sys

import numpy as np

from refgov.simulation import RunConfig, run

CASES = (
    ("paper", {}),
    ("rest-at-target", {"initial_rad": (1.0, 1.0)}),
    ("inertia+30", {"plant_inertia_scale": 1.3}),
)
GAINS = (0.0, 0.05, 0.2, 1.0)


def main(argv: list[str]) -> int:
    if len(argv) > 1:
        print(__doc__.strip().splitlines()[3].strip(), file=sys.stderr)
        return 2
    robust = argv[0] if argv else None
    for name, settings in CASES:
        for gain in GAINS:
            config = RunConfig(
                "governor-constrained",
                duration_s=8.0,
                robust=robust,
                extra={"disturbance_gain": gain},
                **settings,
            )
            result = run(config)
            late = result.t >= 2.0
            moving = (np.abs(result.qd[late]) > 1e-3).astype(int)
            slips = (np.diff(moving, axis=0) == 1).sum(axis=0)
            travel = np.abs(np.diff(result.q[late], axis=0)).sum(axis=0)
            m = result.metrics
            print(
                f"{name:15s} gain {gain:4.2f}: final error "
                f"{np.round(np.asarray(m['final_error_rad']) * 1e3, 2).tolist()} mrad, "
                f"slips after 2 s {slips.tolist()}, travel after 2 s "
                f"{np.round(travel * 1e3, 1).tolist()} mrad, torque over "
                f"{max(m['torque_violation_nm']):.3g} N m",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
