"""Mutation check: does the test suite catch the bugs users would hit?

Applies a curated list of realistic mutants (one small change each, in
``src/refgov/governor/``, ``recording/``, ``metrics.py``, ``rundir.py``,
``simulation.py``, ``arm.py`` and ``cli.py``), one at a time, to a private copy of the repository,
and runs the suite's fast subset on each with ``-x``. A mutant is *killed* when a test
fails (or the run times out), *survived* when every test passes. The working tree is
never modified.

    python tools/mutation_check.py              # every mutant, prints the score
    python tools/mutation_check.py --list       # the catalogue
    python tools/mutation_check.py --check      # every mutant still applies (no tests run)
    python tools/mutation_check.py --only S5 G1 # some of them

The score is killed / (mutants - equivalent). A mutant marked ``equivalent`` changes no
behaviour a user can observe (its reason is given); it is still run, and the check
reports it if it is killed (then the mark is wrong). Exit code: 0 when every
non-equivalent mutant is killed, 1 when one survived, 2 when the unmutated suite fails
or a mutant no longer applies (its ``old`` text is not found exactly once: the code
changed; update the catalogue). ``--check`` only verifies, in about a second, that every
mutant applies and that the mutated module still compiles (exit 0, or 2 naming the stale
ones): run it after editing a mutated module.

Not run in CI: it takes about an hour on 2 cores (each mutant runs up to the whole fast
subset).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPY = ("src", "tests", "models", "pyproject.toml", "README.md")
FAST_SUBSET = [
    "-x",
    "-q",
    "-p",
    "no:cacheprovider",
    "-m",
    "",  # the slow group too (pyproject's addopts leave it out of a plain run)
    "--ignore=tests/peers/test_peers.py",  # the CasADi/SLSQP peers: ~20 s, no mutated module
    "--ignore=tests/test_comparison.py",  # report and figures: ~6 s, no mutated module
]


@dataclass(frozen=True)
class Mutant:
    id: str
    path: str  # relative to src/refgov/
    old: str
    new: str
    what: str
    equivalent: str = ""  # why the mutant changes no observable behaviour


MUTANTS: list[Mutant] = [
    # ------------------------------------------------------------------ metrics.py
    Mutant(
        "S1",
        "metrics.py",
        "band = np.maximum(SETTLING_BAND * np.abs(goal - initial), SETTLING_FLOOR_RAD)",
        "band = np.maximum(SETTLING_BAND * np.full_like(goal, abs(goal[0] - initial[0])),"
        " SETTLING_FLOOR_RAD)",
        "every joint's settling band from joint 1's step",
    ),
    Mutant(
        "M1",
        "metrics.py",
        "elif outside[-1] == len(t) - 1:",
        "elif outside[-1] == len(t):",
        "a joint outside its band at the end counts as settled",
    ),
    Mutant(
        "M2",
        "metrics.py",
        "out.append(float(t[outside[-1] + 1]))",
        "out.append(float(t[outside[-1]]))",
        "settling time one sample early (the last sample outside the band)",
    ),
    Mutant(
        "M3",
        "metrics.py",
        "return np.maximum(np.abs(tau_cmd).max(axis=0) - limits, 0.0)",
        "return np.maximum(tau_cmd.max(axis=0) - limits, 0.0)",
        "torque violation ignores negative torques",
    ),
    Mutant(
        "M4",
        "metrics.py",
        "below = limits[:, 0] - q.min(axis=0)",
        "below = 0.0 * q.min(axis=0)",
        "joint violation ignores the lower limit",
    ),
    Mutant(
        "M5",
        "metrics.py",
        "excursion = np.where(direction != 0, past.max(axis=0), np.abs(q - goal).max(axis=0))",
        "excursion = past.max(axis=0)",
        "overshoot of a joint with no step is 0",
    ),
    Mutant(
        "M6",
        "metrics.py",
        '"final_error_rad": lst(goal - q[-1]),',
        '"final_error_rad": lst(q[-1] - goal),',
        "final error with the wrong sign",
    ),
    Mutant(
        "M7",
        "metrics.py",
        '"p99": float(np.percentile(a, 99)),',
        '"p99": float(np.percentile(a, 95)),',
        "p99 is the 95th percentile",
    ),
    Mutant(
        "M8",
        "metrics.py",
        "return (np.abs(target - q) * dt[:, None]).sum(axis=0)",
        "return np.abs(target - q).sum(axis=0) * dt[0]",
        "IAE assumes a uniform grid",
    ),
    # --------------------------------------------------------------- simulation.py
    Mutant(
        "S4",
        "simulation.py",
        "rng = np.random.default_rng(config.seed)",
        "rng = np.random.default_rng()",
        "measurement noise from an unseeded generator",
    ),
    Mutant(
        "N1",
        "simulation.py",
        "rng = np.random.default_rng(config.seed)",
        "rng = np.random.default_rng(0)",
        "the seed is ignored",
    ),
    Mutant(
        "N2",
        "simulation.py",
        "qdm += rng.normal(0.0, config.noise_qd_rad_s, n)",
        "qdm += rng.normal(0.0, config.noise_q_rad, n)",
        "velocity noise drawn with the angle's sigma",
    ),
    Mutant(
        "N3",
        "simulation.py",
        "qm, qdm = q[k].copy(), qd[k].copy()",
        "qm, qdm = q[k], qd[k]",
        "the noise is added into the recorded trajectory (aliasing)",
    ),
    Mutant(
        "N4",
        "simulation.py",
        "q_ref[k : k + n_sub] = pd.q_ref  # held until the next update",
        "q_ref[k] = pd.q_ref",
        "the held reference is recorded on the update rows only",
    ),
    Mutant(
        "N5",
        "simulation.py",
        "    tau_applied *= gear\n",
        "",
        "applied torque in motor units, not joint torque",
    ),
    Mutant(
        "N6",
        "simulation.py",
        "if data.time < tk:",
        "if data.time < 0:",
        "a diverged run is not detected",
    ),
    # ------------------------------------------------------------------- rundir.py
    Mutant(
        "S3",
        "rundir.py",
        "        shutil.rmtree(staging, ignore_errors=True)\n        _remove_empty(created)",
        "        _remove_empty(created)",
        "the staging folder is left behind when writing fails",
    ),
    Mutant(
        "R1",
        "rundir.py",
        "        shutil.rmtree(staging, ignore_errors=True)\n        _remove_empty(created)",
        "        shutil.rmtree(staging, ignore_errors=True)",
        "parent folders created for a failed run are left behind",
    ),
    Mutant(
        "R2",
        "rundir.py",
        "    except BaseException:\n        shutil.rmtree(staging",
        "    except Exception:\n        shutil.rmtree(staging",
        "an interrupt (Ctrl-C) while writing leaves the staging folder",
    ),
    Mutant(
        "R3",
        "rundir.py",
        "    if old is not None:\n        shutil.rmtree(old, ignore_errors=True)",
        "    if old is not None:\n        pass",
        "the replaced run is left beside the new one",
    ),
    Mutant(
        "R4",
        "rundir.py",
        "    if recording:\n        from refgov.recording import write_recording",
        "    if True:\n        from refgov.recording import write_recording",
        "--no-recording is ignored",
    ),
    # ------------------------------------------------------------------ recording/
    Mutant(
        "S2a",
        "recording/governor.py",
        "        log_prediction_frames(stream, v, frame_list)\n",
        "",
        "no governor/prediction/frame/** (axes, ticks, limit lines of the 2D plot)",
    ),
    Mutant(
        "S2b",
        "recording/recorder.py",
        'limit_line(stream, f"{tbase}/limit_hi", f"+τmax ({kind})", tau_max,'
        " t_span, COLOR_LIMIT_HI)",
        "pass",
        "no torques/<joint>/limit_hi",
    ),
    Mutant(
        "S2c",
        "recording/governor.py",
        "    for kind in kinds:\n        mask = kind_arr == kind",
        "    for kind in kinds[:0]:\n        mask = kind_arr == kind",
        "no governor/fallback_marker/<kind>",
    ),
    Mutant(
        "C1",
        "recording/recorder.py",
        'limit_line(stream, f"{tbase}/limit_hi", f"+τmax ({kind})", tau_max,'
        " t_span, COLOR_LIMIT_HI)",
        'limit_line(stream, f"{tbase}/limit_hi", f"+τmax ({kind})", -tau_max,'
        " t_span, COLOR_LIMIT_HI)",
        "the upper torque limit line drawn at -limit",
    ),
    Mutant(
        "C2",
        "recording/recorder.py",
        "error = v.target_rad - v.q_rad",
        "error = v.q_rad - v.target_rad",
        "recorded error with the wrong sign",
    ),
    Mutant(
        "C3",
        "recording/governor.py",
        'idx = np.searchsorted(gov.t_s, gov.fallback_t_s, side="right") - 1',
        'idx = np.searchsorted(gov.t_s, gov.fallback_t_s, side="left") - 1',
        "fallback markers at the previous update's level",
    ),
    Mutant(
        "C4",
        "recording/governor.py",
        "send_scalars(stream, path, gov.t_s, np.ascontiguousarray(gov.reference_rad[:, j]))",
        "send_scalars(stream, path, gov.t_s, np.ascontiguousarray(gov.reference_rad[:, 0]))",
        "every joint's governor reference is joint 1's",
    ),
    Mutant(
        "C5",
        "recording/recorder.py",
        "            stream.disconnect()\n            tmp.unlink(missing_ok=True)",
        "            stream.disconnect()",
        "the recorder's temporary file is left behind on failure",
    ),
    Mutant(
        "C6",
        "recording/governor.py",
        "        if gov.nsl is not None:\n            _log_nsl(stream, v, gov,"
        " gov.nsl, frame_list)\n",
        "",
        "no governor/nsl/** (MPC-NSL's gaps, segments, simulated samples)",
    ),
    Mutant(
        "C7",
        "recording/governor.py",
        '("point_gap", nsl.point_gap_nm, "single point off by", LINE_WIDTH_PX),\n'
        '            ("correction", nsl.correction_nm, "linearised off by", 1.0),',
        '("point_gap", nsl.correction_nm, "single point off by", LINE_WIDTH_PX),\n'
        '            ("correction", nsl.point_gap_nm, "linearised off by", 1.0),',
        "governor/nsl/<joint>/point_gap and .../correction swapped",
    ),
    Mutant(
        "C8",
        "governor/report.py",
        "relinearized[k, np.asarray(starts, dtype=int) - 1] = True",
        "relinearized[k, np.asarray(starts, dtype=int)] = True",
        "relinearisation markers one sample late on the prediction plots",
    ),
    # ------------------------------------------------------------------- governor/
    Mutant(
        "S5",
        "governor/governor.py",
        "self.v = self.v + self.settings.disturbance_gain * (x - self.x_pred)",
        "self.v = self.v - self.settings.disturbance_gain * (x - self.x_pred)",
        "disturbance estimate v(k) updated with the wrong sign",
    ),
    Mutant(
        "G1",
        "governor/stages.py",
        "if self._screen(prediction, z, False, xa)[0]:  # the box included",
        "if self._screen(prediction, z, False, xa)[1]:  # the box included",
        "closed form judged by new rows only (a broken carried row passes)",
    ),
    Mutant(
        "G2",
        "governor/governor.py",
        "self.x_pred = xa[: 2 * n, 1]",
        "self.x_pred = xa[: 2 * n, 0]",
        "x_pred is the current state, not the one-sample prediction",
    ),
    Mutant(
        "G3",
        "governor/governor.py",
        "r = self.r_prev + dr0",
        "r = self.r_prev + z[n : 2 * n]",
        "the second planned move is applied instead of the first",
    ),
    Mutant(
        "G4",
        "governor/stages.py",
        'STAGES = ("qp", "softened", "relaxed", "soft")',
        'STAGES = ("qp", "softened", "soft")',
        "no relaxed stage in the fallback chain",
    ),
    Mutant(
        "G5",
        "governor/stages.py",
        "return np.vstack([prev[1:], np.zeros((1, n))]).reshape(nz)",
        "return np.vstack([prev[:-1], np.zeros((1, n))]).reshape(nz)",
        "the previous plan is not shifted by one sample",
    ),
    Mutant(
        "G6",
        "governor/stages.py",
        'if self.last_plan is None or self.last_plan.how == "hold":',
        "if self.last_plan is None:",
        "a held reference is 'shifted' instead of held",
    ),
    Mutant(
        "G7",
        "governor/stages.py",
        "MAX_REFINEMENTS = 12",
        "MAX_REFINEMENTS = 2",
        "refinement cap 2: plans not checked clean",
    ),
    Mutant(
        "G8",
        "governor/refinement.py",
        "j_idx[(i_idx == 0) & (j_idx == 0) & np.isin(c_idx, jc)] = 1",
        "pass",
        "the current angle (no reference changes it) is screened as a row",
    ),
    Mutant(
        "G9",
        "governor/refinement.py",
        "        inside = self._joint_box is None or all(",
        "        inside = True or all(",
        "an arm resting inside the joint margin keeps the full margin",
    ),
    Mutant(
        "G10",
        "governor/governor.py",
        "self._weights = CostWeights.build(s.psi, s.lam, s.horizon, s.control_horizon)",
        "self._weights = CostWeights.build(s.lam, s.psi, s.horizon, s.control_horizon)",
        "tracking and increment weights swapped",
    ),
    Mutant(
        "G11",
        "governor/refinement.py",
        "KEEP_TOL = 0.05",
        "KEEP_TOL = -1.0",
        "no rows carried to the next step",
    ),
    Mutant(
        "G12",
        "governor/stages.py",
        "SEED_JUMP_ROWS = True",
        "SEED_JUMP_ROWS = False",
        "QPs start without the jump torque rows",
    ),
    Mutant(
        "G13",
        "governor/governor.py",
        "if float(np.abs(dr0).max()) >= at_bound:",
        "if float(np.abs(z).max()) >= at_bound:",
        "increment_bound_applied_steps counts planned moves, not applied ones",
    ),
    Mutant(
        "G14",
        "governor/refinement.py",
        "hi = np.where(q > lim[:, 1], hi, np.minimum(np.maximum(hi, q), lim[:, 1]))\n"
        + " " * 16
        + "lo = np.where(q < lim[:, 0], lo, np.maximum(np.minimum(lo, q), lim[:, 0]))",
        "hi = np.minimum(np.maximum(hi, q), lim[:, 1])\n"
        + " " * 16
        + "lo = np.maximum(np.minimum(lo, q), lim[:, 0])",
        "an arm past its limit gets a bound at the limit (held there, not brought back)",
    ),
    Mutant(
        "G15",
        "governor/governor.py",
        "        if finite and np.isfinite(P).all() and np.isfinite(qv).all():",
        "        if True:",
        "a non-finite prediction is solved on, not held with its event",
    ),
    Mutant(
        "G16",
        "governor/stages.py",
        "            if self._solves >= MAX_SOLVES:\n"
        "                return None, build_ms, solve_ms, result\n",
        "",
        "MAX_SOLVES not enforced inside a stage",
    ),
    Mutant(
        "G17",
        "governor/stages.py",
        "        if deadline is None:\n            return\n        calls",
        "        if True:\n            return\n        calls",
        "the deadline is never checked between solves",
    ),
    Mutant(
        "G18",
        "governor/stages.py",
        "if best is None or excess < best[0]:",
        "if best is None or excess > best[0]:",
        "the deadline fallback applies the worst candidate",
    ),
    # ------------------------------------------------ governor/ MPC-NSL verification
    Mutant(
        "V3",
        "governor/checks.py",
        "        if self.free_response is None or not self.refiner.bounds:\n  "
        "          return False",
        "        if True:\n            return False",
        "the applied sample is never verified on the nonlinear model",
    ),
    Mutant(
        "V4",
        "governor/checks.py",
        "prediction.offset[:, :, 0] += correction",
        "prediction.offset[:, :, 0] -= correction",
        "the verification's correction applied with the wrong sign",
    ),
    Mutant(
        "V5",
        "governor/checks.py",
        "            prediction.version += 1\n            # the verified samples may use",
        "            # the verified samples may use",
        "the corrected prediction keeps its version (QP rows cached without the correction)",
    ),
    Mutant(
        "V6",
        "governor/checks.py",
        "            excess = self._sample_excess(y + correction, skip_first)",
        "            excess = -np.inf",
        "a verified sample over its rows is applied without a re-solve",
    ),
    Mutant(
        "V7",
        "governor/checks.py",
        "q_sim, qd_sim, tau_sim, x_end = self.sample_check.simulate(x0, refs, m)",
        "q_sim, qd_sim, tau_sim, x_end = self.sample_check.simulate(\n"
        "                x0, np.broadcast_to(prediction.r_prev, refs.shape), m\n"
        "            )",
        "the sample check simulates with the held reference r_prev, not the plan's r0",
    ),
    Mutant(
        "V8",
        "governor/checks.py",
        "            gap = np.abs(\n",
        "            gap = (\n",
        "verification probes compared signed (a model too high by any amount passes)",
    ),
    Mutant(
        "V9",
        "governor/checks.py",
        "self._friction_by[samples] = (*bounds, np.concatenate(bounds))",
        "self._friction_by[samples] = (*bounds, np.concatenate((bounds[0], bounds[0])))",
        "near-bounds test with the joint slack (rad) for the torque rows",
    ),
    Mutant(
        "V10",
        "governor/checks.py",
        "return bool(np.any(y.max(axis=0) + slack > hi) or np.any(y.min(axis=0) - slack < lo))",
        "return bool(np.any(y.max(axis=0) + slack > hi))",
        "near-bounds test on the upper side only",
    ),
    Mutant(
        "V11",
        "governor/verification.py",
        "accel = np.dot(np.abs(inv_mass), coulomb_nm) * (2.0 * SAFETY)",
        "accel = np.dot(np.abs(inv_mass), coulomb_nm) * SAFETY",
        "friction bound from fs, not 2 fs (the PD's compensation forgotten)",
    ),
    Mutant(
        "V12",
        "governor/verification.py",
        "return dq, np.dot(np.abs(mass), kp * dq + kd * (accel * span))",
        "return dq, np.dot(np.abs(mass), kp * dq)",
        "friction torque bound without the velocity (Kd) term",
    ),
    Mutant(
        "V13",
        "governor/refinement.py",
        "                hi = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, lim[:, 1] - bound.hi)\n"
        "                lo = np.fmin(VERIFIED_SLACK * JOINT_MARGIN_RAD, bound.lo - lim[:, 0])",
        "                hi = lo = np.full(len(lim), VERIFIED_SLACK * JOINT_MARGIN_RAD)",
        "VERIFIED_SLACK lets a bound relaxed onto its limit pass the real limit",
    ),
    Mutant(
        "V14",
        "governor/verification.py",
        "        tau -= arm.coulomb_nm * np.where(np.abs(qd) > band, np.sign(qd), 0.0)\n",
        "",
        "the simulated sample's torques keep the PD's Coulomb term",
    ),
    # ------------------------------------------------ governor/ MPC-NSL free response
    Mutant(
        "F1",
        "governor/free_response.py",
        "return np.concatenate((moves[1:].ravel(), np.zeros(n)))",
        "return previous.copy()",
        "the nominal plan is the previous plan as is, not shifted",
    ),
    Mutant(
        "F2",
        "governor/free_response.py",
        "            prediction.offset = offset\n",
        "",
        "the free response's nonlinear correction is dropped",
    ),
    Mutant(
        "F3",
        "governor/free_response.py",
        "W[j, a], W[j, b] = 1.0 - w, w",
        "W[j, a], W[j, b] = w, 1.0 - w",
        "the correction's interpolation weights reversed inside a sample",
    ),
    Mutant(
        "F4",
        "governor/free_response.py",
        "        if dq.max() <= RELINEARIZE_Q_RAD and dqd.max() <= RELINEARIZE_QD_RAD_S:\n"
        "            return seg, maps, points, starts",
        "        if True:\n            return seg, maps, points, starts",
        "segments never relinearised (one torque map along the horizon)",
    ),
    Mutant(
        "F5",
        "governor/free_response.py",
        "gap = np.abs(exact - model)",
        "gap = exact - model",
        "the cheap probes test compares signed gaps with the skip tolerance",
    ),
    Mutant(
        "F6",
        "governor/free_response.py",
        "ratio = float((np.abs(d_probe) / self.skip_nm).max())",
        "ratio = float((d_probe / self.skip_nm).max())",
        "the probes' ratio signed (a model too high is never corrected)",
    ),
    Mutant(
        "F7",
        "governor/free_response.py",
        "D[far:, 1:-1] = (1 - w) * D[far:, :1] + w * D[far:, -1:]",
        "D[far : Np - 1, 1:-1] = (1 - w) * D[far : Np - 1, :1] + w * D[far : Np - 1, -1:]",
        "the horizon's last sample left out of the far samples' interpolation",
    ),
    Mutant(
        "F8",
        "governor/free_response.py",
        "        prediction.Zj = powers[:m]\n",
        "        prediction.Zj = powers[1 : m + 1]\n",
        "intra-sample powers Z^j off by one step",
    ),
    Mutant(
        "P1",
        "governor/prediction.py",
        'return _cached(("ramp", m), lambda: np.arange(m) / m)',
        'return _cached(("ramp", m), lambda: np.arange(1, m + 1) / m)',
        "the disturbance enters one physics step early inside a sample",
    ),
    Mutant(
        "P2",
        "governor/prediction.py",
        "        Zs[:nx, -1] += v\n",
        "",
        "v(k) left out of the sample-to-sample prediction",
    ),
    Mutant(
        "P3",
        "governor/prediction.py",
        "            g = g + self.offset[j, y, i]\n",
        "            pass\n",
        "the QP rows leave out the nonlinear correction (screening has it)",
    ),
    Mutant(
        "P4",
        "governor/prediction.py",
        "            h = self.H2s[self.seg[i], j * ny + y]",
        "            h = self.H2s[0, j * ny + y]",
        "the QP rows use the first segment's map for every sample",
    ),
    Mutant(
        "L1",
        "governor/linearization.py",
        "torque[:, n:nx] -= mass * self.kd",
        "torque[:, n:nx] += mass * self.kd",
        "torque Jacobian with the wrong sign of the D term",
    ),
    Mutant(
        "L2",
        "governor/linearization.py",
        "    model.dof_frictionloss[:] = 0.0\n",
        "    pass\n",
        "the prediction model keeps MuJoCo's dry friction",
    ),
    Mutant(
        "L3",
        "governor/linearization.py",
        "    model.jnt_limited[:] = 0\n",
        "",
        "MuJoCo's joint limits left on in the prediction model",
    ),
    Mutant(
        "K1",
        "governor/constraints.py",
        "hi=limits_rad[:, 1] - margin_rad,",
        "hi=limits_rad[:, 1] + margin_rad,",
        "the upper joint margin points outwards",
    ),
    Mutant(
        "K2",
        "governor/constraints.py",
        "bound = limit_nm * (1.0 - margin) - coulomb_nm",
        "bound = limit_nm * (1.0 - margin)",
        "the torque bound leaves no room for the PD's Coulomb term",
    ),
    Mutant(
        "K3",
        "governor/solver.py",
        "FEASIBILITY_TOL = 1e-6",
        "FEASIBILITY_TOL = 1e-1",
        "solver results and plans accepted 10 % over a row",
    ),
    Mutant(
        "Q1",
        "governor/qp.py",
        "err = f.reshape(n, -1) - q_desired.T",
        "err = q_desired.T - f.reshape(n, -1)",
        "tracking cost with the wrong sign of the error",
    ),
    Mutant(
        "Q2",
        "governor/qp.py",
        "            [sp.csc_matrix((k, nz)), -eye],\n        ],",
        "            [sp.csc_matrix((k, nz)), 0 * eye],\n        ],",
        "soft QP slacks may go negative",
    ),
    Mutant(
        "Q3",
        "governor/qp.py",
        "            [sp.csc_matrix(G_out[slack]), -eye],",
        "            [sp.csc_matrix(G_out[slack]), eye],",
        "soft QP's slack with the wrong sign (G z + s <= h: tighter, not softer)",
    ),
    Mutant(
        "V1",
        "governor/solver.py",
        "    if residual > FEASIBILITY_TOL:",
        "    if False:",
        "a solver's x is not checked against the rows",
    ),
    Mutant(
        "V2",
        "governor/solver.py",
        "if not solution.found or x is None:",
        "if x is None:",
        "qpsolvers' found flag is not checked",
    ),
    # ------------------------------------------------- governor/ the uncertainty set
    Mutant(
        "U1",
        "governor/robust.py",
        "return MultiPrediction([prediction, *(models[1 + k] for k in self.members)])",
        "return MultiPrediction([prediction, *(models[1 + k] for k in self.members[:1])])",
        "only the first member vertex keeps rows",
    ),
    Mutant(
        "U2",
        "governor/robust.py",
        "one = np.concatenate((noise[:n], np.dot(np.abs(lin.T_x), noise)))",
        "one = np.concatenate((noise[:n], np.zeros(n)))",
        "the noise tightens the joint rows only (its effect on the PD torque ignored)",
    ),
    Mutant(
        "U3",
        "governor/robust.py",
        "if w[k + 1] >= MEMBER_SHARE * w.max())",
        "if w[k] >= MEMBER_SHARE * w.max())",
        "membership read from the wrong weight (vertex k judged by model k, off by one)",
    ),
    Mutant(
        "U4",
        "governor/robust.py",
        "k = min(self.members, key=",
        "k = max(self.members, key=",
        "the cost predicts with the heaviest member, not the lightest",
    ),
    Mutant(
        "U5",
        "governor/robust.py",
        "return np.clip(q_des, lo + back, hi - back)",
        "return q_des",
        "a target beyond a limit is not clipped inside the rows",
    ),
    Mutant(
        "U6",
        "governor/robust.py",
        "            if not near:\n                continue",
        "            if True:\n                continue",
        "no vertex's samples are simulated on its nonlinear plant",
    ),
    Mutant(
        "U7",
        "governor/robust.py",
        "y = Y[:, :, :last] + correction",
        "y = Y[:, :, :last]",
        "a vertex's simulated samples are judged on its linear prediction",
    ),
    Mutant(
        "U8",
        "governor/stages.py",
        "checks = [self.sample_check, *(self.vertices[k].check for k in self.members)]",
        "checks = [self.sample_check]",
        "the shifted plan is checked on the nominal plant only",
    ),
    Mutant(
        "U9",
        "governor/uncertainty.py",
        "return [c for c in corners if c != (1.0, 0.0)]",
        "return [c for c in corners if c != (1.0, 0.0)][:-1]",
        "the heaviest corner of the set (inertia high, payload high) left out",
    ),
    Mutant(
        "U10",
        "governor/uncertainty.py",
        "            if lo > hi:\n",
        "            if False:\n",
        "an uncertainty set with LO > HI accepted",
    ),
    Mutant(
        "U11",
        "governor/uncertainty.py",
        "SIGMAS = 3.0",
        "SIGMAS = 1.0",
        "the rows tightened by one standard deviation of the noise, not three",
    ),
    Mutant(
        "U12",
        "governor/uncertainty.py",
        "self.weights = (1 - ESTIMATE_GAIN) * self.weights + ESTIMATE_GAIN * w",
        "self.weights = self.weights",
        "the plant estimate never moves (every vertex keeps its rows for good)",
    ),
    Mutant(
        "U13",
        "arm.py",
        "    model.dof_armature[:] *= inertia_scale\n",
        "",
        "a plant's inertia factor leaves the armature unscaled",
    ),
    Mutant(
        "U14",
        "arm.py",
        "inertia = model.body_inertia[last] + shift(m0, c0 - c1) + shift(payload_kg, tip - c1)",
        "inertia = model.body_inertia[last] + shift(m0, c0 - c1)",
        "the payload's own inertia about the new centre of mass left out",
    ),
    Mutant(
        "U15",
        "recording/robust.py",
        "np.ascontiguousarray(env[key][:, 0, j]),",
        "np.ascontiguousarray(env[key][:, 0, 0]),",
        "every joint's torque envelope in the recording is joint 1's",
    ),
    Mutant(
        "U16",
        "governor/robust.py",
        "VERTEX_SAMPLES = 2\n",
        "VERTEX_SAMPLES = 1\n",
        "only the applied sample of each vertex is checked on its nonlinear plant",
    ),
    Mutant(
        "U17",
        "governor/robust.py",
        "                if ahead:\n                    for i in range(1, last):",
        "                if False:\n                    for i in range(1, last):",
        "a vertex's later simulated samples never force a re-solve",
    ),
    Mutant(
        "U18",
        "governor/refinement.py",
        "        if needed <= room:\n            return room\n",
        "        if True:\n            return room\n",
        "a full working set takes no new row (the plan over them is used unverified)",
    ),
    Mutant(
        "U19",
        "governor/stages.py",
        "                if self.increment.broken(z).size:",
        "                if False:",
        "a capped plan past the increment box is applied",
    ),
    # ------------------------------------------------------------------------ cli.py
    Mutant(
        "X1",
        "cli.py",
        '    if gov.get("fallbacks"):\n        sys.stderr.write(',
        "    if False:\n        sys.stderr.write(",
        "a run on governor fallbacks prints no warning",
    ),
]


def applicability(m: Mutant, root: Path = ROOT) -> str:
    """Why mutant ``m`` does not apply to the sources under ``root`` ("" when it does):
    its file is missing, its ``old`` text is not found exactly once, or the mutated module
    does not compile."""
    target = root / "src" / "refgov" / m.path
    if not target.is_file():
        return f"no file src/refgov/{m.path}"
    original = target.read_text()
    count = original.count(m.old)
    if count != 1:
        return f"{m.old!r} found {count} times in {m.path}"
    if m.new == m.old:
        return "new text equals old text"
    try:
        compile(original.replace(m.old, m.new), str(target), "exec")
    except SyntaxError as exc:
        return f"the mutated {m.path} does not compile: {exc.msg} (line {exc.lineno})"
    return ""


def check(mutants: list[Mutant], root: Path = ROOT) -> int:
    """Print every mutant that does not apply; 0 when all do, else 2."""
    ids = [m.id for m in MUTANTS]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    stale = [(m, why) for m in mutants if (why := applicability(m, root))]
    for m, why in stale:
        print(f"{m.id:4} STALE: {why}")
    for i in twice:
        print(f"{i:4} DUPLICATE id in the catalogue")
    print(f"{len(mutants) - len(stale)} of {len(mutants)} mutants apply")
    return 2 if stale or twice else 0


def _copy_repo(dest: Path) -> None:
    for name in COPY:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dest / name)


def _pytest(copy: Path, extra: list[str], timeout_s: float) -> tuple[str, str, float]:
    """Run the fast subset in ``copy``; returns (outcome, first failing test, seconds)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy / "src")  # ahead of the editable install's path
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    cmd = [sys.executable, "-m", "pytest", *FAST_SUBSET, *extra]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return "timeout", "", time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    if proc.returncode == 0:
        return "passed", "", seconds
    found = re.search(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, re.MULTILINE)
    first = found.group(1) if found else proc.stdout.strip().splitlines()[-1:]
    return "failed", str(first if isinstance(first, str) else " ".join(first)), seconds


def _check_imports_copy(copy: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(copy / "src"))
    out = subprocess.run(
        [sys.executable, "-c", "import refgov; print(refgov.__file__)"],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).is_relative_to(copy):
        raise SystemExit(f"refgov imports from {out}, not from the copy {copy}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--list", action="store_true", help="print the catalogue and exit")
    parser.add_argument(
        "--check",
        action="store_true",
        help="only check that every mutant applies (its text found once, still compiles)",
    )
    parser.add_argument("--only", nargs="+", metavar="ID", help="run these mutants only")
    parser.add_argument(
        "--pytest-args", default="", help="extra pytest arguments (e.g. a -k selection)"
    )
    args = parser.parse_args(argv)

    mutants = MUTANTS
    if args.only:
        unknown = set(args.only) - {m.id for m in MUTANTS}
        if unknown:
            parser.error(f"unknown mutant ids {sorted(unknown)}")
        mutants = [m for m in MUTANTS if m.id in args.only]
    if args.list:
        for m in mutants:
            mark = f"  [equivalent: {m.equivalent}]" if m.equivalent else ""
            print(f"{m.id:4} {m.path:28} {m.what}{mark}")
        return 0
    if args.check:
        return check(mutants)

    extra = args.pytest_args.split()
    with tempfile.TemporaryDirectory(prefix="refgov-mutants-") as tmp:
        copy = Path(tmp)
        _copy_repo(copy)
        _check_imports_copy(copy)
        outcome, first, baseline_s = _pytest(copy, extra, timeout_s=1800)
        print(f"unmutated fast subset: {outcome} in {baseline_s:.1f} s", flush=True)
        if outcome != "passed":
            print(f"the unmutated suite must pass first ({first})")
            return 2
        timeout_s = max(60.0, 4 * baseline_s)
        results: list[tuple[Mutant, str, str, float]] = []
        stale = []
        for m in mutants:
            why = applicability(m, copy)
            if why:
                stale.append(m)
                print(f"{m.id:4} STALE ({why})", flush=True)
                continue
            target = copy / "src" / "refgov" / m.path
            original = target.read_text()
            target.write_text(original.replace(m.old, m.new))
            try:
                outcome, first, seconds = _pytest(copy, extra, timeout_s)
            finally:
                target.write_text(original)
            status = "survived" if outcome == "passed" else "killed"
            if outcome == "timeout":
                first = f"(timeout after {timeout_s:.0f} s)"
            note = " (marked equivalent)" if m.equivalent else ""
            print(f"{m.id:4} {status:8} {seconds:6.1f} s  {m.what}{note}  {first}", flush=True)
            results.append((m, status, first, seconds))

    killed = [r for r in results if r[1] == "killed"]
    survived = [r for r in results if r[1] == "survived"]
    equivalent = [r for r in survived if r[0].equivalent]
    real = [r for r in survived if not r[0].equivalent]
    wrong_marks = [r for r in killed if r[0].equivalent]
    scored = len(results) - len(equivalent)
    print()
    print(
        f"score: {len(killed)} killed of {scored} non-equivalent mutants"
        + (f" = {100 * len(killed) / scored:.0f} %" if scored else "")
        + f" ({len(equivalent)} equivalent survivors, {len(stale)} stale)"
    )
    for m, *_ in equivalent:
        print(f"  equivalent {m.id}: {m.what}: {m.equivalent}")
    for m, *_ in real:
        print(f"  SURVIVED {m.id}: {m.path}: {m.what}")
    for m, *_ in wrong_marks:
        print(f"  {m.id} is marked equivalent but was killed: check the mark")
    if stale:
        return 2
    return 1 if real else 0


if __name__ == "__main__":
    raise SystemExit(main())
