"""An Allan fit as an ``imu`` preset (``conf/imu/*.yaml``), and reading presets.

The preset holds the noise fields a static record identifies (:data:`NOISE_FIELDS`, each
triad's value over its three axes); the other datasheet fields (:data:`UNIDENTIFIABLE`:
turn-on bias, scale factor, misalignment, quantisation) are copied from a given base preset
or written as comments saying why they are left at the schema's defaults
(:func:`preset_yaml`).
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from ...base.sensors import DATASHEET_KEYS, ImuSpec
from .curve import KINDS
from .fit import TERMS, ImuFit

PRESET_DIR = Path(__file__).resolve().parents[2] / "conf" / "imu"
"""insim's IMU presets (``conf/imu/*.yaml``)."""
NOISE_FIELDS = TERMS
"""The :class:`~insim.base.sensors.SensorSpec` fields a static record identifies (the fitted
:data:`~insim.analysis.allan.fit.TERMS`)."""
UNIDENTIFIABLE = {
    "bias_sd": "not identifiable from a static log (turn-on bias: one constant per switch-on, "
               "removed with the mean)",
    "scale_sd": "not identifiable from a static log (scale factor: multiplies the constant inputs at "
                "rest, so it only adds a constant)",
    "misalign_sd": "not identifiable from a static log (misalignment: couples the constant inputs at "
                   "rest, so it only adds a constant)",
    "quantum": "not fitted (quantisation's Allan term 3 Q^2/T^2 shows at the shortest cluster times "
               "only; read the LSB from the datasheet)",
}
"""The other datasheet fields and why a static Allan fit leaves them alone."""


def read_preset(path) -> dict:
    """An IMU preset file (``conf/imu/*.yaml``) as a dict (``{}`` for an empty file)."""
    return yaml.safe_load(Path(path).read_text()) or {}


def preset_spec(preset: dict) -> ImuSpec:
    """The :class:`~insim.base.sensors.ImuSpec` of a preset dict (missing keys are the
    schema's defaults)."""
    return ImuSpec.from_datasheet(dict(preset.get("gyro") or {}), dict(preset.get("accel") or {}))


def _round(v: float) -> float:
    return float(f"{v:.4g}")


def preset(fit: ImuFit, base: dict | None = None, rate_hz: float | None = None) -> dict:
    """The fitted triads as an IMU preset dict (datasheet keys and units of
    ``conf/imu/*.yaml``): each triad's noise fields are :meth:`SensorFit.combined` (RMS over
    the axes; the Gauss-Markov sd and time over the axes where the time is identified, with
    none an sd of 0 and the base's ``gm_tau_s`` or the schema's 3600 s), the fields of
    :data:`UNIDENTIFIABLE` are copied from ``base`` when it gives them, and ``rate_hz`` is
    written when given."""
    out: dict = {}
    if rate_hz is not None:
        out["rate_hz"] = float(f"{rate_hz:.9g}")
    for kind in KINDS:
        s = fit.sensor(kind)
        keys = DATASHEET_KEYS[kind]
        given = dict((base or {}).get(kind) or {})
        block: dict = {}
        for si in NOISE_FIELDS:
            key, unit = keys[si]
            value = s.combined(si)[0]
            if si == "gm_tau":
                if not math.isfinite(value):
                    value = float(given.get(key, 3600.0))
                block[key] = _round(value)
            else:
                block[key] = _round(value / unit)
        for si in UNIDENTIFIABLE:
            key = keys[si][0]
            if key in given:
                block[key] = given[key]
        out[kind] = block
    preset_spec(out)  # the datasheet's own checks (finite, non-negative, bounded)
    return out


def preset_yaml(fit: ImuFit, base: dict | None = None, rate_hz: float | None = None,
                base_name: str | None = None) -> str:
    """:func:`preset` as the text of a ``conf/imu/*.yaml`` file, with comments: how it was
    made, and the fields a static record cannot identify (copied from ``base`` and named
    ``base_name``, or left at the schema's defaults)."""
    p = preset(fit, base, rate_hz)
    lines = [f"# IMU noise fitted from a static record of {fit.duration_s / 3600:.4g} h at {fit.fs:g} Hz by "
             "Allan variance (insim.analysis.allan):",
             "# overlapping Allan variance, weighted least-squares fit of white noise, rate random walk and",
             "# a first-order Gauss-Markov bias; each value is the RMS over the three axes (gm_tau_s: the",
             "# geometric mean). Per-axis values and 95 % intervals: fit.csv / fit.md beside this file."]
    if "rate_hz" in p:
        lines.append(f"rate_hz: {yaml.safe_dump(p['rate_hz']).splitlines()[0]}")
    for kind in KINDS:
        lines.append(f"{kind}:")
        for key, value in p[kind].items():
            lines.append("  " + yaml.safe_dump({key: value}, default_flow_style=False).strip())
        for si, why in UNIDENTIFIABLE.items():
            key = DATASHEET_KEYS[kind][si][0]
            if key in p[kind]:
                continue
            lines.append(f"  # {key}: {why}; schema default 0")
        copied = [k for k in (DATASHEET_KEYS[kind][si][0] for si in UNIDENTIFIABLE) if k in p[kind]]
        if base_name and copied:
            lines.append(f"  # {', '.join(copied)}: {base_name}'s (not identifiable from a static log)")
    return "\n".join(lines) + "\n"


def write_preset(path, fit: ImuFit, base: dict | None = None, rate_hz: float | None = None,
                 base_name: str | None = None) -> Path:
    """Write :func:`preset_yaml` to ``path`` and check it reads back as the same preset."""
    path = Path(path)
    text = preset_yaml(fit, base, rate_hz, base_name)
    if yaml.safe_load(text) != preset(fit, base, rate_hz):
        raise AssertionError("the preset YAML does not read back as written")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
