"""The ERG's default parameters: the rule and its grid (the README's "The explicit
reference governor").

    python tools/erg_grid.py [--quick]

Runs the ``erg`` scenario on the paper's case (step to [1, 1] rad, 5 s) for every point of
:data:`refgov.baselines.explicit_governor.DEFAULT_GRID` (static margin at its default),
prints one line per point (IAE per joint and summed, settling time per joint, peak
torque, overshoot, final error, violations), then the point the rule picks: the smallest
summed IAE (ties: the smaller kappa, then the larger influence margin, then the larger
smoothing). Settling is printed, not ranked: on the paper's arm the elbow's dry friction
(0.93 N m on 0.19 kg m^2 at Kp = 60: a dead zone of about 80 mrad once the PD's
compensation is off) decides where the elbow stops, so its settling time jumps from
point to point. ``--quick`` runs the kappa values only, at the default margins.
"""

from __future__ import annotations

import itertools
import sys
import time

import numpy as np

from refgov.arm import load_arm
from refgov.baselines.explicit_governor import DEFAULT_GRID, ErgSettings
from refgov.simulation import RunConfig, run


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    arm = load_arm()
    base = ErgSettings()
    grid = DEFAULT_GRID
    points = (
        [(k, base.influence_rad, base.smoothing_rad) for k in grid["kappa"]]
        if quick
        else list(itertools.product(grid["kappa"], grid["influence_rad"], grid["smoothing_rad"]))
    )
    rows = []
    start = time.perf_counter()
    print(
        f"{'kappa':>7} {'zeta':>6} {'eta':>6} {'IAE rad s':>15} {'sum':>6} {'settling s':>15} "
        f"{'peak tau N m':>14} {'overshoot deg':>14} {'final err rad':>16} viol"
    )
    for kappa, zeta, eta in points:
        extra = {"erg_kappa": kappa, "erg_influence_rad": zeta, "erg_smoothing_rad": eta}
        m = run(RunConfig("erg", extra=extra), arm).metrics
        iae = float(sum(m["iae_rad_s"]))
        rows.append((iae, kappa, -zeta, -eta))
        settle = ", ".join("never" if s is None else f"{s:.2f}" for s in m["settling_time_s"])
        viol = max(m["torque_violation_nm"]) + max(m["joint_violation_rad"])
        print(
            f"{kappa:>7g} {zeta:>6g} {eta:>6g} "
            f"{', '.join(f'{v:.3f}' for v in m['iae_rad_s']):>15} {iae:>6.3f} {settle:>15} "
            f"{', '.join(f'{v:.1f}' for v in m['peak_commanded_torque_nm']):>14} "
            f"{', '.join(f'{v:.2f}' for v in m['overshoot_deg']):>14} "
            f"{', '.join(f'{v:.4f}' for v in m['final_error_rad']):>16} {viol:g}",
            flush=True,
        )
    best = min(rows)
    print(
        f"rule (smallest summed IAE): kappa = {best[1]:g} 1/s, influence = {-best[2]:g} rad, "
        f"smoothing = {-best[3]:g} rad ({len(rows)} points, "
        f"{time.perf_counter() - start:.0f} s); defaults: kappa = {base.kappa:g}, "
        f"influence = {base.influence_rad:g}, smoothing = {base.smoothing_rad:g}"
    )
    return 0 if np.isfinite(best[0]) else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
