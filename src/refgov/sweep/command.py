"""The shell command that reproduces one case of a sweep.

A ``refgov run`` command line when every setting that differs from RunConfig's defaults
has a ``refgov run`` flag; otherwise a Python one-liner over the public API
(``RunConfig`` and ``run``) with the same settings. Floats are written with ``repr``, so
the command rebuilds the case's configuration exactly.
"""

from __future__ import annotations

import dataclasses
import shlex
from typing import Any

CLI_FLAGS: dict[str, str] = {
    "target_rad": "--target",
    "initial_rad": "--initial",
    "duration_s": "--duration",
    "reference": "--reference",
    "quintic_time_s": "--quintic-time",
    "pd_mode": "--pd-mode",
    "solver": "--solver",
    "model": "--model",
    "keyframe": "--keyframe",
    "kp": "--kp",
    "kd": "--kd",
    "psi": "--psi",
    "lam": "--lam",
    "prediction": "--prediction",
    "deadline_ms": "--deadline-ms",
    "work_budget": "--work-budget",
    "sample_time_s": "--ts",
    "horizon": "--horizon",
    "torque_limit_nm": "--torque-limit",
    "robust": "--robust",
    "plant_inertia_scale": "--plant-inertia-scale",
    "payload_kg": "--payload-kg",
    "noise_q_rad": "--noise-q",
    "noise_qd_rad_s": "--noise-qd",
    "seed": "--seed",
    "velocity_limit_rad_s": "--velocity-limit",
    "min_distance_m": "--min-distance",
}
"""RunConfig fields that ``refgov run`` takes as flags (besides the scenario)."""

SWITCHES: dict[str, tuple[Any, str]] = {
    "collision_constraints": (False, "--no-collision-constraints"),
}
"""RunConfig fields that ``refgov run`` sets by a flag without a value: (the value the
flag gives, the flag)."""

ALWAYS = ("target_rad", "initial_rad", "duration_s")
"""Flags written even at their default value, so the command reads on its own."""

NOISE_FIELDS = ("noise_q_rad", "noise_qd_rad_s")
"""RunConfig's ``seed`` seeds the measurement noise only: it matters when these are > 0."""


def _defaults() -> dict[str, Any]:
    from refgov.simulation import RunConfig

    out: dict[str, Any] = {}
    for f in dataclasses.fields(RunConfig):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _number(value: Any) -> str:
    return repr(float(value))


def robust_text(value: Any) -> str:
    """The ``--robust`` text of an uncertainty set (its text, a table of its fields or
    the set itself), every number written exactly."""
    from refgov.simulation import RunConfig

    robust = RunConfig(robust=value).uncertainty_set
    if robust is None:
        return ""
    (i_lo, i_hi), (p_lo, p_hi) = robust.inertia, robust.payload_kg
    return (
        f"inertia={_number(i_lo)}:{_number(i_hi)},payload={_number(p_lo)}:{_number(p_hi)},"
        f"noise_q={_number(robust.noise_q_rad)},noise_qd={_number(robust.noise_qd_rad_s)}"
    )


def _flag_value(value: Any) -> str:
    if isinstance(value, dict):  # an uncertainty set's fields: its --robust text
        return robust_text(value)
    if isinstance(value, tuple | list):
        return ",".join(_number(v) for v in value)
    if isinstance(value, int | float) and not isinstance(value, bool):
        return _number(value)
    return str(value)


def _settings(config: dict[str, Any]) -> dict[str, Any]:
    """The settings of ``config`` that differ from RunConfig's defaults (seed only if
    there is noise), plus the scenario."""
    defaults = _defaults()
    noisy = any(
        isinstance(config.get(k), int | float) and config.get(k, 0) > 0 for k in NOISE_FIELDS
    )
    out: dict[str, Any] = {}
    for key, value in config.items():
        if key == "seed" and not noisy:
            continue
        if key == "scenario" or key not in defaults or value != defaults[key]:
            out[key] = value
    return out


def python_command(config: dict[str, Any], out: str | None = None) -> str:
    """``python -c "..."``: run the case through the Python API (and save it to ``out``)."""
    args = ", ".join(f"{k}={v!r}" for k, v in _settings(config).items())
    code = f"from refgov.simulation import RunConfig, run; r = run(RunConfig({args}))"
    if out is not None:
        code += f"; from refgov.rundir import save; save(r, {out!r})"
    code += "; print(r.metrics['joint_violation_rad'], r.metrics['torque_violation_nm'])"
    if any(c in code for c in '"$`\\!'):
        return f"python -c {shlex.quote(code)}"
    return f'python -c "{code}"'


def cli_command(config: dict[str, Any], out: str | None = None) -> str | None:
    """``refgov run ...`` for ``config``, or None if a setting has no ``refgov run`` flag."""
    settings = _settings(config)
    if any(k != "scenario" and k not in CLI_FLAGS and k not in SWITCHES for k in settings):
        return None
    parts = ["refgov", "run", shlex.quote(str(config.get("scenario", _defaults()["scenario"])))]
    for key, flag in CLI_FLAGS.items():
        if key in settings or key in ALWAYS:
            value = config.get(key, _defaults()[key])
            if value is None:  # the arm's default: the flag left out means the same
                continue
            # --flag=VALUE: a negative angle list is not taken for an option
            whole = key in ("seed", "work_budget", "horizon")
            text = str(int(value)) if whole else _flag_value(value)
            parts.append(f"{flag}={shlex.quote(text)}")
    for key, (value, flag) in SWITCHES.items():
        if key in settings and settings[key] == value:
            parts.append(flag)
    if out is not None:
        parts.append(f"--out={shlex.quote(out)}")
    return " ".join(parts)


def reproduce_command(config: dict[str, Any], out: str | None = None) -> str:
    """The shortest exact command for this case: ``refgov run`` if it can, else Python."""
    return cli_command(config, out) or python_command(config, out)
