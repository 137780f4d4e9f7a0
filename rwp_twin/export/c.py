"""The C source of an export, rendered from ``templates/`` with :class:`string.Template`.

The templates hold the C by hand, kernel for kernel beside the twin's (each function
names the Python one it mirrors); what is filled in is the provenance, the slot indices
(taken from the twin's layout modules, so that a moved slot moves in the C too) and the
numbers of the export, each written with :func:`repr` (17 significant digits: the double
read back is the double written). ``export gains`` writes the gains alone, with the same
provenance, as C, JSON or TOML.
"""

from __future__ import annotations

import json
import math
import string
from importlib import resources
from pathlib import Path

from rwp_twin.control import layout as control_layout
from rwp_twin.control import swing_up
from rwp_twin.errors import UserError
from rwp_twin.estimators import layout as estimator_layout
from rwp_twin.export.spec import ExportSpec
from rwp_twin.plant import friction

HEADER = "rwp_controller.h"
SOURCE = "rwp_controller.c"
FILES = (HEADER, SOURCE)
"""What ``export c`` writes into ``--out``."""
GAIN_FORMATS = ("c", "json", "toml")

_EST_UNITS: dict[str, str] = {
    "P_A1": "1/s^2: a1 = m*l*g/J",
    "P_B1": "rad/(s^2*A): b1 = -k/J",
    "P_B2": "rad/(s^2*A): b2 = (J + J_r)*k/(J*J_r)",
    "P_SCHEME": "0 euler, 1 implicit",
    "P_MAX_SUBSTEP": "s: longest Heun sub-step",
    "P_PENDULUM_ALPHA": "-: pendulum HOMD alpha",
    "P_PENDULUM_K1": "rad^(1-alpha)/s: pendulum HOMD k1",
    "P_PENDULUM_K2": "rad^(2-2*alpha)/s^2: pendulum HOMD k2",
    "P_WHEEL_ALPHA": "-: wheel HOMD alpha",
    "P_WHEEL_K1": "rad^(1-alpha)/s: wheel HOMD k1",
    "P_WHEEL_K2": "rad^(2-2*alpha)/s^2: wheel HOMD k2",
    "P_HOMD_BIAS_L": "-: bias injection L (< 0)",
    "P_REDUCED_L0": "-: switching gain L0 (> 0)",
    "P_OBSERVER_L1": "1/s: injection l1",
    "P_OBSERVER_L2": "1/s^2: injection l2",
    "P_OBSERVER_L3": "1/s: injection l3",
    "P_CANONICAL_C0": "1/s^3: error polynomial c0",
    "P_CANONICAL_C1": "1/s^2: error polynomial c1",
    "P_CANONICAL_C2": "1/s: error polynomial c2",
    "P_CANONICAL_COS_GUARD": "-: smallest |cos q|",
    "P_PENDULUM_CUTOFF": "rad/s: pendulum low-pass cut-off",
    "P_WHEEL_CUTOFF": "rad/s: wheel low-pass cut-off",
}
_HOMD_PAIR = ("P_PENDULUM_ALPHA", "P_PENDULUM_K1", "P_PENDULUM_K2",
              "P_WHEEL_ALPHA", "P_WHEEL_K1", "P_WHEEL_K2")
_WHEEL = ("P_WHEEL_ALPHA", "P_WHEEL_K1", "P_WHEEL_K2")
_EST_SLOTS: dict[str, tuple[str, ...]] = {
    "homd": _HOMD_PAIR,
    "homd-bias": (*_HOMD_PAIR, "P_HOMD_BIAS_L"),
    "constant-gain": ("P_MAX_SUBSTEP", *_WHEEL, "P_OBSERVER_L1", "P_OBSERVER_L2",
                      "P_OBSERVER_L3"),
    "canonical": ("P_MAX_SUBSTEP", *_WHEEL, "P_CANONICAL_C0", "P_CANONICAL_C1",
                  "P_CANONICAL_C2", "P_CANONICAL_COS_GUARD"),
    "reduced": (*_HOMD_PAIR, "P_REDUCED_L0"),
    "finite-difference": ("P_PENDULUM_CUTOFF", "P_WHEEL_CUTOFF"),
}
"""The slots each kind reads, beyond the model's (P_A1, P_B1, P_B2, P_SCHEME)."""
_CTRL_UNITS: tuple[tuple[str, str], ...] = (
    ("CP_K1", "A/rad: gain on theta"),
    ("CP_K2", "A*s/rad: gain on theta_dot"),
    ("CP_K3", "A*s/rad: gain on the wheel speed"),
    ("CP_MAX_CURRENT", "A: current clamp"),
    ("CP_TILT_LIMIT", "rad: tilt cut-off of catch and balance"),
    ("CP_START_MODE", "mode after a reset (RWP_MODE_*)"),
    ("CP_AFTER_FALL", "0 stay, 1 swing-up, 2 disarm"),
    ("CP_LAW+LAW_GAIN", "A*s^3/rad^3: swing-up gain G"),
    ("CP_LAW+LAW_TARGET", "rad^2/s^2: swing-up target energy E*"),
    ("CP_LAW+LAW_START_SPEED", "rad/s: below it swing-up pushes with the window"),
    ("CP_LAW+LAW_WHEEL_SOFT", "rad/s: wheel speed where pumping is scaled down"),
    ("CP_LAW+LAW_WHEEL_LIMIT", "rad/s: wheel speed where pumping stops"),
    ("CP_A1", "1/s^2: model a1"),
    ("CP_B1", "rad/(s^2*A): model b1"),
    ("CP_B2", "rad/(s^2*A): model b2"),
    ("CP_MAX_VOLTAGE", "V: drive supply U_max"),
    ("CP_RESISTANCE", "ohm: winding resistance R"),
    ("CP_TORQUE_CONSTANT", "N*m/A: torque constant k"),
    ("CP_SLAB_ROW", "-: catching slab w_theta"),
    ("CP_SLAB_ROW+1", "s: catching slab w_theta_dot"),
    ("CP_SLAB_ROW+2", "s: catching slab w_wheel_speed"),
    ("CP_SLAB_REACH", "rad: catching slab reach"),
    ("CP_CATCH_ENTER", "-: swing-up hands over inside this fraction of the reach"),
    ("CP_CATCH_EXIT", "-: catch gives up beyond this fraction of the reach"),
    ("CP_SETTLE_BAND", "rad: |theta| within which catch settles"),
    ("CP_SETTLE_TIME", "s: settled this long, catch becomes balance"),
    ("CP_WHEEL_TERM_LIMIT", "A: bound on k3*wheel_speed (inf: none)"),
)


def _template(name: str) -> string.Template:
    text = resources.files("rwp_twin.export").joinpath("templates", name).read_text("utf-8")
    return string.Template(text)


def c_number(value: float, real: str) -> str:
    """``value`` as a C literal of type ``real``, exact for double (17 digits)."""
    value = float(value)
    if math.isnan(value):
        return "RWP_NAN"
    if math.isinf(value):
        return "RWP_INF" if value > 0 else "(-RWP_INF)"
    text = repr(value)
    if real == "float":
        text += "f"
    return f"({text})" if value < 0 else text


def _slot_index(name: str) -> int:
    total = 0
    for part in name.split("+"):
        if part.isdigit():
            total += int(part)
        elif hasattr(control_layout, part):
            total += int(getattr(control_layout, part))
        else:
            total += int(getattr(swing_up, part))
    return total


def slot_defines() -> str:
    """``#define RWP_<NAME> <index>`` for every slot and code of the twin's layouts."""
    lines = []
    for module, prefixes in (
        (estimator_layout, ("KIND_", "P_", "S_", "STATE_SIZE", "PARAM_SIZE", "SCHEME_")),
        (control_layout, ("CP_", "CS_", "CONTROLLER_", "LQR_SIZE", "AFTER_FALL_")),
        (swing_up, ("LAW_",)),
    ):
        for name in sorted(vars(module)):
            value = getattr(module, name)
            if not name.startswith(prefixes) or name.endswith("_NAMES") or name == "SCHEMES":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                continue
            text = str(value) if isinstance(value, int) else f"RWP_C({value!r})"
            lines.append(f"#define RWP_{name} {text}")
    # The friction law block's offsets share swing-up's LAW_ prefix: FRICTION_LAW_* here.
    for name in sorted(vars(friction)):
        value = getattr(friction, name)
        if name.startswith("LAW_") and isinstance(value, int):
            lines.append(f"#define RWP_FRICTION_{name} {value}")
    return "\n".join(lines)


def provenance(spec: ExportSpec) -> list[str]:
    """The provenance lines: version, command, parameters' digest, rate, every constant."""
    real = spec.real
    k1, k2, k3 = spec.controller.K
    lines = [
        f"rwp-twin {spec.version}, {spec.created}",
        f"command: {spec.command}",
        f"parameters: {spec.params_source or 'given'}, sha256 {spec.params_digest}",
        f"rate {spec.rate:g} Hz (period {spec.period!r} s); estimator {spec.estimator_name} "
        f"(kind {spec.kind}); start mode {spec.mode}; after a fall "
        f"{spec.controller.after_fall}; real {real}",
        f"gains K = ({k1!r} A/rad, {k2!r} A*s/rad, {k3!r} A*s/rad); I = -K*(theta, "
        "theta_dot, wheel_speed)",
        "",
        "estimator constants (rwp_est_p[], P_* slots):",
    ]
    est = spec.est_params
    for name in ("P_A1", "P_B1", "P_B2", "P_SCHEME", *_EST_SLOTS[spec.estimator_name]):
        index = getattr(estimator_layout, name)
        lines.append(f"  {name:<22} = {est[index]!r:<24} [{_EST_UNITS[name]}]")
    lines.append("controller constants (rwp_ctrl_p[], CP_* slots):")
    ctrl = spec.ctrl_params
    for name, unit in _CTRL_UNITS:
        lines.append(f"  {name:<22} = {ctrl[_slot_index(name)]!r:<24} [{unit}]")
    limits = spec.limits
    lines += [
        "supervisor and loop:",
        f"  {'max_current':<22} = {limits.max_current!r:<24} [A: clamp of what is sent]",
        f"  {'tilt_limit':<22} = {limits.tilt_limit!r:<24} [rad: band of catch and balance]",
        f"  {'wheel_speed_limit':<22} = {limits.wheel_speed_limit!r:<24} [rad/s: trips]",
        f"  {'stale_limit':<22} = {limits.stale_limit!r:<24} [s: oldest reading acted on]",
        f"  {'speed_window':<22} = {limits.speed_window!r:<24} [s: wheel-speed baseline]",
        f"  {'max_missed_periods':<22} = {spec.max_missed_periods!r:<24} [periods without a "
        "reading: trip, start afresh]",
    ]
    return lines


def _comment(lines: list[str]) -> str:
    # "*/" inside a line would end the comment early (a command line could hold one).
    return "\n".join(f" * {line}".rstrip().replace("*/", "* /") for line in lines)


def render(spec: ExportSpec) -> dict[str, str]:
    """The two files of the export: name → text."""
    real = spec.real
    values = {
        "provenance": _comment(provenance(spec)),
        "real": real,
        "real_name": real,
        "real_is_double": "1" if real == "double" else "0",
        "kind": str(spec.kind),
        "estimator": spec.estimator_name,
        "rate_hz": repr(spec.rate),
        "start_mode": str(control_layout.MODE_NAMES.index(spec.mode)),
        "after_fall": str(control_layout.AFTER_FALL_NAMES.index(spec.controller.after_fall)),
        "k1": c_number(spec.controller.K[0], "double"),
        "k2": c_number(spec.controller.K[1], "double"),
        "k3": c_number(spec.controller.K[2], "double"),
        "state_size": str(estimator_layout.STATE_SIZE),
        "ctrl_state_size": str(control_layout.CONTROLLER_STATE_SIZE),
        "command": spec.command.replace("*/", "* /"),
        "slots": slot_defines(),
        "param_size": str(estimator_layout.PARAM_SIZE),
        "ctrl_size": str(control_layout.CONTROLLER_SIZE),
        "est_params": ",\n".join(f"    {c_number(v, real)}" for v in spec.est_params),
        "ctrl_params": ",\n".join(f"    {c_number(v, real)}" for v in spec.ctrl_params),
        "sup_max_current": c_number(spec.limits.max_current, real),
        "sup_tilt_limit": c_number(spec.limits.tilt_limit, real),
        "sup_wheel_speed_limit": c_number(spec.limits.wheel_speed_limit, real),
        # Times stay double whatever the real type (the header says why).
        "sup_stale_limit": c_number(spec.limits.stale_limit, "double"),
        "sup_speed_window": c_number(spec.limits.speed_window, "double"),
        "period": c_number(spec.period, "double"),
        "max_missed_periods": c_number(float(spec.max_missed_periods), "double"),
        "rest_speed": c_number(swing_up.REST_SPEED, real),
    }
    return {
        HEADER: _template(HEADER + ".tmpl").substitute(values),
        SOURCE: _template(SOURCE + ".tmpl").substitute(values),
    }


def check_out_dir(out: str | Path) -> Path:
    """``--out`` as a folder to write into (made if absent, its parent must exist)."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise UserError(f"--out {out}: is a file, not a folder")
    if not path.exists() and not path.parent.is_dir():
        raise UserError(f"--out {out}: its folder {path.parent} does not exist")
    return path


def write_export(spec: ExportSpec, out: str | Path) -> list[Path]:
    """Render and write the export into ``out`` (checked first); the paths written."""
    folder = check_out_dir(out)
    files = render(spec)
    folder.mkdir(exist_ok=True)
    written = []
    for name, text in files.items():
        target = folder / name
        target.write_text(text, encoding="utf-8")
        written.append(target)
    return written


def gains_text(spec: ExportSpec, fmt: str) -> str:
    """The gains, clamp and cut-off with the export's provenance, as C, JSON or TOML."""
    if fmt not in GAIN_FORMATS:
        raise UserError(f"--format: expected one of {', '.join(GAIN_FORMATS)}, got {fmt!r}")
    k = spec.controller.K
    lines = provenance(spec)[:5]
    if fmt == "json":
        return json.dumps({
            "provenance": lines,
            "rate_hz": spec.rate,
            "K": list(k),
            "K_units": ["A/rad", "A*s/rad", "A*s/rad"],
            "max_current_a": spec.controller.max_current,
            "tilt_limit_rad": spec.controller.tilt_limit,
        }, indent=2) + "\n"
    if fmt == "toml":
        head = "\n".join(f"# {line}" for line in lines)
        return (
            f"{head}\n[controller]\nrate_hz = {spec.rate!r}\n"
            f"K = [{k[0]!r}, {k[1]!r}, {k[2]!r}]  # A/rad, A*s/rad, A*s/rad\n"
            f"max_current = {spec.controller.max_current!r}  # A\n"
            f"tilt_limit = {spec.controller.tilt_limit!r}  # rad\n"
        )
    head = "/*\n" + _comment(lines) + "\n */"
    return (
        f"{head}\n/* I = -K*(theta, theta_dot, wheel_speed), clamped to +-max_current */\n"
        f"static const double rwp_K[3] = {{{k[0]!r}, {k[1]!r}, {k[2]!r}}};"
        "  /* A/rad, A*s/rad, A*s/rad */\n"
        f"static const double rwp_max_current = {spec.controller.max_current!r};  /* A */\n"
        f"static const double rwp_tilt_limit = {spec.controller.tilt_limit!r};  /* rad */\n"
    )
