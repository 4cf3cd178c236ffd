"""How far the commanded torque leaves the robust governor's recorded torque envelope.

    python tools/envelope_gap.py [--robust SET] [--noise-q RAD --noise-qd RAD_S] [--duration S]

Runs the constrained robust governor on the paper's step and prints, per joint, the
largest excess of the PD's commanded torque over the set's predicted envelope of the
applied sample (``RobustTrace.torque_lo_nm`` / ``torque_hi_nm`` at i = 0, over the
sample's physics steps), then the same with the envelope widened by the PD's Coulomb
level fs (which the prediction leaves out), and by fs plus the noise's tightening of the
torque rows (SIGMAS |T_x| sigma, linearised here at the true state: the governor's own is
at the measured one and is not logged), and the physics step of the sample (j) where
the excess without the Coulomb term is largest.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from refgov.governor.robust import shrink
from refgov.pd import COULOMB_DEADBAND_RAD_S, coulomb_sign
from refgov.recording.traces import governor_trace
from refgov.simulation import RunConfig, run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robust", default="inertia=0.7:1.3,payload=0:1")
    parser.add_argument("--noise-q", type=float, default=0.0)
    parser.add_argument("--noise-qd", type=float, default=0.0)
    parser.add_argument("--duration", type=float, default=5.0)
    args = parser.parse_args(argv)
    config = RunConfig(
        "governor-constrained",
        duration_s=args.duration,
        robust=args.robust,
        noise_q_rad=args.noise_q,
        noise_qd_rad_s=args.noise_qd,
    )
    result = run(config)
    gov = result.supervisor
    robust = governor_trace(gov).robust
    m, n = gov.substeps, result.arm.n
    fs = result.arm.coulomb_nm
    tau = result.tau_cmd
    coulomb = fs * coulomb_sign(result.qd, COULOMB_DEADBAND_RAD_S)
    raw, with_fs, with_both = (np.full(n, -np.inf) for _ in range(3))
    by_step = np.full((m, n), -np.inf)
    for k in range(len(gov.t_log)):
        idx = np.arange(k * m, min((k + 1) * m, tau.shape[0]))
        lo, hi = robust.torque_lo_nm[k, 0], robust.torque_hi_nm[k, 0]
        if not idx.size or not np.isfinite(hi).all():
            continue
        x = np.concatenate((result.q[idx[0]], result.qd[idx[0]]))
        noise = shrink(gov.noise_sigmas, gov.linearizer.linearize(x, gov.r_log[k]), 1)
        noise = np.zeros(n) if noise is None else noise[n : 2 * n]
        for out, widen in ((raw, 0.0), (with_fs, fs), (with_both, fs + noise)):
            excess = np.maximum(tau[idx] - hi - widen, lo - widen - tau[idx])
            out[:] = np.maximum(out, excess.max(axis=0))
        without = tau[idx] - coulomb[idx]
        excess = np.maximum(without - hi, lo - without)
        by_step[: idx.size] = np.maximum(by_step[: idx.size], excess)
    print(f"fs [N m]: {np.round(fs, 3).tolist()}")
    print(f"commanded past the envelope [N m]: {np.round(raw, 3).tolist()}")
    print(f"past the envelope widened by fs [N m]: {np.round(with_fs, 3).tolist()}")
    print(f"past the envelope widened by fs and the noise [N m]: {np.round(with_both, 3).tolist()}")
    print(
        "without the Coulomb term: worst step of the sample j = "
        f"{by_step.argmax(axis=0).tolist()}, at j = 0: {np.round(by_step[0], 4).tolist()}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
