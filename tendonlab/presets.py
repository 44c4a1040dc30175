"""Typed preset schema: TOML loading, strict validation, overrides and TOML export.

A preset is one TOML file (see ``presets/two_link.toml`` for a fully commented example) that
describes one experiment: the arm (a URDF), the tendon routing, the actuators, the tendon
elasticity, the desired trajectory, the initial condition, the controller gains and the
parameter mismatch of the adaptive controller's initial estimates.

Loading is strict (style note 6): an unknown key, a value of the wrong type or length, a
non-positive gain, a bad enum value, a missing required key, a joint / link name that is
not in the URDF, a missing URDF or mesh file, or a routing matrix ``J_j`` of rank < n all
raise :class:`tendonlab.errors.PresetError`, whose one-line message names the file, the
dotted key and the offending value, e.g.::

    /.../presets/two_link.toml: gains.k = -1.0: must be > 0

Keys inside arrays of tables use 0-based indices: ``tendons.1.crossings.0.radius``.

Entry points
------------
``load_preset(path_or_name, **overrides)``, ``find_preset(name)``, ``list_presets()``,
``Preset.replace(**overrides)``, ``Preset.to_toml()`` / ``Preset.save(path)``.

Overrides use dotted keys, ``"gains.k"`` (or ``gains__k`` as a Python keyword); string values
are parsed as TOML values (``"2.0"`` -> 2.0, ``"[1, 2]"`` -> [1, 2], ``"true"`` -> True) and
fall back to the plain string (``"smooth"``). Setting ``elasticity.law`` or
``trajectory.kind`` by an override drops the keys that belong only to the other law / kind
(unless they are overridden too), so ``--set elasticity.law=stiffening --set elasticity.k1=2e4
--set elasticity.k3=5e7`` works on a linear preset.

Units follow the schema comments: lengths [m], angles [rad], times [s], masses [kg],
inertias [kg m^2], viscous frictions [N m s], stiffnesses [N/m] (and [N/m^3] for k3),
forces [N].
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
import tomli_w

from tendonlab.errors import PresetError

if TYPE_CHECKING:  # pragma: no cover
    from tendonlab.model.routing import Routing

__all__ = [
    "LAWS", "PRETENSION_MODES", "TRAJECTORY_KINDS", "GAIN_NAMES",
    "Crossing", "PathPoint", "Tendon", "Actuators", "Elasticity", "Pretension", "Trajectory",
    "Initial", "Gains", "Adaptation", "Mismatch", "Preset", "UrdfInfo",
    "load_preset", "find_preset", "list_presets", "presets_dir", "parse_urdf",
]

LAWS = ("linear", "stiffening")
PRETENSION_MODES = ("smooth", "constant", "none")
TRAJECTORY_KINDS = ("sinusoid", "point_to_point")
GAIN_NAMES = ("alpha1", "alpha2", "alpha3", "k", "Ks", "kf", "kL",
              "kn1", "kn2", "kn3", "kn4", "kn5", "kn6", "kf1", "kf2", "Jbar")

# keys that belong to one elasticity law / trajectory kind only
_LAW_KEYS = {"linear": ("K",), "stiffening": ("k1", "k3")}
_KIND_KEYS = {"sinusoid": ("offset", "amplitude", "omega", "phase"),
              "point_to_point": ("waypoints", "segment_time", "hold_time")}

# defaults of the optional entries
DEFAULT_DURATION = 20.0          # [s]
DEFAULT_PRETENSION = ("smooth", 20.0, 0.5)   # mode, lambda0 [N], beta [1/N]


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------

def _values_equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
                and a.shape == b.shape and bool(np.array_equal(a, b)))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_values_equal(x, y) for x, y in zip(a, b))
    return bool(a == b)


class _Record:
    """Field-by-field equality for frozen dataclasses holding numpy arrays.

    Fields declared with ``compare=False`` (provenance such as ``Preset.file``) are ignored.
    """

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_values_equal(getattr(self, f.name), getattr(other, f.name))
                   for f in dataclasses.fields(self) if f.compare)  # type: ignore[arg-type]

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable

    def __setstate__(self, state: dict[str, Any]) -> None:
        # unpickled arrays come back writeable: restore the read-only flag
        for v in state.values():
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
        self.__dict__.update(state)


def _ro(x: Any) -> np.ndarray:
    """float64 copy of ``x`` with the writeable flag cleared."""
    a = np.array(x, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Crossing(_Record):
    """One crossing of a tendon over a joint pulley: ``J_j[i, j] = side * radius``."""

    joint: str          # arm joint crossed (one of Preset.joints)
    radius: float       # pulley radius = moment arm [m] (> 0)
    side: int           # +1 or -1 (sign convention of eq. (1), (3))


@dataclass(frozen=True, eq=False)
class PathPoint(_Record):
    """A point of a tendon's drawn path (display only), in the frame of a URDF link."""

    link: str           # URDF link name
    xyz: np.ndarray     # (3,) position in that link's frame [m]


@dataclass(frozen=True, eq=False)
class Tendon(_Record):
    """One tendon and its actuator (tendons are listed in actuator order)."""

    name: str
    rotor_joint: str                    # continuous URDF joint drawn as this actuator's rotor
    crossings: tuple[Crossing, ...]     # joints crossed, defines row i of J_j
    path: tuple[PathPoint, ...] = ()    # polyline for drawing only


@dataclass(frozen=True, eq=False)
class Actuators(_Record):
    """Actuator parameters of eq. (2), each of shape (m,)."""

    J: np.ndarray       # reflected rotor inertia [kg m^2] (> 0)
    B: np.ndarray       # reflected viscous friction [N m s] (>= 0)
    R_a: np.ndarray     # actuator pulley radius [m] (> 0)


@dataclass(frozen=True, eq=False)
class Elasticity(_Record):
    """Tendon law f_t(l), elementwise.

    ``law == "linear"``: f = K l, stored with ``k1 = K``, ``k3 = 0``.
    ``law == "stiffening"``: f = k1 l + k3 l^3, stored with ``K = k1`` (small-strain stiffness f'(0)).
    So ``f = k1 l + k3 l^3`` holds for both laws.
    ``pull_only``: f = max(f_law(l), 0) -- outside the theorem (f' > 0 fails at slack).
    """

    law: str            # "linear" | "stiffening"
    K: float            # f'(0) [N/m]
    k1: float           # [N/m] (> 0)
    k3: float           # [N/m^3] (>= 0)
    pull_only: bool = False


@dataclass(frozen=True, eq=False)
class Pretension(_Record):
    """Null-space pretension in f_d (13), derivation [D4].

    ``"smooth"``: log-sum-exp, keeps f_d >= lambda0 N; ``"constant"``: f_d = P g + lambda0 N;
    ``"none"``: the paper's f_d = P g.
    """

    mode: str           # "smooth" | "constant" | "none"
    lambda0: float      # [N] (>= 0)
    beta: float         # [1/N] (> 0)


@dataclass(frozen=True, eq=False)
class Trajectory(_Record):
    """Desired trajectory q_d(t) (evaluate it with :class:`tendonlab.trajectory.DesiredTrajectory`).

    ``"sinusoid"``: q_d = offset + amplitude * sin(omega t + phase), per joint; the
    point-to-point fields are None.
    ``"point_to_point"``: from each waypoint, hold hold_time, then move to the next one
    (cycling back to the first) in segment_time with the C^4 9th-order smoothstep; the
    sinusoid fields are None.
    """

    kind: str
    offset: np.ndarray | None = None        # (n,) [rad]
    amplitude: np.ndarray | None = None     # (n,) [rad]
    omega: np.ndarray | None = None         # (n,) [rad/s] (>= 0)
    phase: np.ndarray | None = None         # (n,) [rad]
    waypoints: np.ndarray | None = None     # (K, n) [rad], K >= 1
    segment_time: float | None = None       # [s] (> 0)
    hold_time: float | None = None          # [s] (>= 0)

    @property
    def n(self) -> int:
        """Number of joints."""
        if self.kind == "sinusoid":
            return int(self.offset.shape[0])  # type: ignore[union-attr]
        return int(self.waypoints.shape[1])  # type: ignore[union-attr]


@dataclass(frozen=True, eq=False)
class Initial(_Record):
    """Initial condition. The actuators are pre-positioned so that f_t(0) = f_d(0) (eta_f(0) = 0)."""

    e0: np.ndarray          # (n,) e(0) = q_d(0) - q(0) [rad]
    qdot0: np.ndarray       # (n,) [rad/s]
    thetadot0: np.ndarray   # (m,) [rad/s]


@dataclass(frozen=True, eq=False)
class Gains(_Record):
    """Controller gains, all > 0 (names as in the paper / derivation [D9])."""

    alpha1: float
    alpha2: float
    alpha3: float
    k: float
    Ks: float
    kf: float
    kL: float
    kn1: float
    kn2: float
    kn3: float
    kn4: float
    kn5: float
    kn6: float
    kf1: float
    kf2: float
    Jbar: float     # known upper bound of J, in (43) [kg m^2]


@dataclass(frozen=True, eq=False)
class Adaptation(_Record):
    """Adaptation gains Gamma*I, Gamma1*I, Gamma2*I of (14), (39), (50) (all > 0)."""

    Gamma: float
    Gamma1: float
    Gamma2: float
    frozen: bool = False    # True: estimates stay at their initial values


@dataclass(frozen=True, eq=False)
class Mismatch(_Record):
    """Initial estimates: phi_r_hat(0) = (1 + link_percent/100) phi_r(nominal), phi_1/2_hat(0) likewise."""

    link_percent: float = 0.0        # [%] (> -100)
    actuator_percent: float = 0.0    # [%] (> -100)
    payload_mass: float = 0.0        # [kg] point mass at the end effector (true arm only) (>= 0)


@dataclass(frozen=True, eq=False)
class Preset(_Record):
    """A validated preset. Build it with :func:`load_preset`, not directly.

    ``file`` (the TOML file), ``source`` (its text, before overrides) and ``overrides``
    (the (dotted key, parsed value) pairs applied on top of it) are provenance and take
    no part in ``==``; everything else is compared field by field.
    """

    name: str
    description: str
    file: Path = field(compare=False)
    source: str = field(compare=False, repr=False)
    urdf: Path                                  # resolved, absolute
    joints: tuple[str, ...]                     # arm joints in chain order (n)
    dt: float                                   # RK4 step [s]
    duration: float                             # default run length [s]
    tendons: tuple[Tendon, ...]                 # m tendons, in actuator order
    actuators: Actuators
    elasticity: Elasticity
    pretension: Pretension
    trajectory: Trajectory
    initial: Initial
    gains: Gains
    adaptation: Adaptation
    mismatch: Mismatch
    overrides: tuple[tuple[str, Any], ...] = field(default=(), compare=False, repr=False)

    @property
    def n(self) -> int:
        """Number of arm joints (links)."""
        return len(self.joints)

    @property
    def m(self) -> int:
        """Number of tendons (actuators)."""
        return len(self.tendons)

    @functools.cached_property
    def routing(self) -> "Routing":
        """The :class:`tendonlab.model.routing.Routing` of this preset (J_j, P, N)."""
        from tendonlab.model.routing import Routing
        return Routing(self)

    def replace(self, **overrides: Any) -> "Preset":
        """A new, re-validated preset with ``overrides`` applied (same rules as :func:`load_preset`)."""
        raw = self.to_dict()
        items = _normalise_overrides(overrides)
        _apply_overrides(raw, items, self.file)
        return _build(raw, self.file, self.source, self.overrides + tuple(items))

    def to_dict(self, relative_to: str | os.PathLike | None = None) -> dict[str, Any]:
        """Plain dict of TOML values with every key explicit (the inverse of validation).

        ``relative_to``: directory the TOML will be written to; the URDF path is then written
        relative to it. By default the URDF path is absolute.
        """
        urdf = str(self.urdf)
        if relative_to is not None:
            urdf = Path(os.path.relpath(self.urdf, Path(relative_to).resolve())).as_posix()
        t = self.trajectory
        if t.kind == "sinusoid":
            traj = {"kind": t.kind, "offset": _lst(t.offset), "amplitude": _lst(t.amplitude),
                    "omega": _lst(t.omega), "phase": _lst(t.phase)}
        else:
            traj = {"kind": t.kind, "waypoints": _lst(t.waypoints),
                    "segment_time": float(t.segment_time), "hold_time": float(t.hold_time)}
        e = self.elasticity
        if e.law == "linear":
            elast: dict[str, Any] = {"law": e.law, "K": float(e.K)}
        else:
            elast = {"law": e.law, "k1": float(e.k1), "k3": float(e.k3)}
        elast["pull_only"] = bool(e.pull_only)
        return {
            "name": self.name,
            "description": self.description,
            "urdf": urdf,
            "joints": list(self.joints),
            "dt": float(self.dt),
            "duration": float(self.duration),
            "tendons": [
                {"name": td.name, "rotor_joint": td.rotor_joint,
                 "crossings": [{"joint": c.joint, "radius": float(c.radius), "side": int(c.side)}
                               for c in td.crossings],
                 "path": [{"link": p.link, "xyz": _lst(p.xyz)} for p in td.path]}
                for td in self.tendons],
            "actuators": {"J": _lst(self.actuators.J), "B": _lst(self.actuators.B),
                          "R_a": _lst(self.actuators.R_a)},
            "elasticity": elast,
            "pretension": {"mode": self.pretension.mode, "lambda0": float(self.pretension.lambda0),
                           "beta": float(self.pretension.beta)},
            "trajectory": traj,
            "initial": {"e0": _lst(self.initial.e0), "qdot0": _lst(self.initial.qdot0),
                        "thetadot0": _lst(self.initial.thetadot0)},
            "gains": {g: float(getattr(self.gains, g)) for g in GAIN_NAMES},
            "adaptation": {"Gamma": float(self.adaptation.Gamma),
                           "Gamma1": float(self.adaptation.Gamma1),
                           "Gamma2": float(self.adaptation.Gamma2),
                           "frozen": bool(self.adaptation.frozen)},
            "mismatch": {"link_percent": float(self.mismatch.link_percent),
                         "actuator_percent": float(self.mismatch.actuator_percent),
                         "payload_mass": float(self.mismatch.payload_mass)},
        }

    def to_toml(self, relative_to: str | os.PathLike | None = None) -> str:
        """TOML text that loads back equal to this preset (``load_preset`` of it ``==`` self).

        ``relative_to``: directory the text will be saved in, to write the URDF path relative
        to it (default: absolute URDF path, which resolves from anywhere).
        """
        head = (f"# tendonlab preset (written by Preset.to_toml from {self.file.name})\n"
                "# units: [m], [rad], [s], [kg], [kg m^2], [N m s], [N/m], [N/m^3], [N]\n")
        return head + _compact_arrays(tomli_w.dumps(self.to_dict(relative_to)))

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_toml` to ``path`` (URDF path relative to it); returns the path."""
        path = Path(path)
        path.write_text(self.to_toml(relative_to=path.resolve().parent), encoding="utf-8")
        return path


_MULTILINE_ARRAY = re.compile(r"\[\n((?:[ \t]+[^\[\]{}\n]+,\n)+)[ \t]*\]")


def _compact_arrays(text: str, width: int = 88) -> str:
    """Put tomli_w's one-item-per-line arrays of scalars on one line when short enough."""
    def repl(mt: re.Match) -> str:
        items = [ln.strip()[:-1] for ln in mt.group(1).splitlines()]
        one = "[" + ", ".join(items) + "]"
        return one if len(one) <= width else mt.group(0)

    return _MULTILINE_ARRAY.sub(repl, text)


def _lst(a: np.ndarray | None) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


# ---------------------------------------------------------------------------------------------
# Finding and loading
# ---------------------------------------------------------------------------------------------

def presets_dir() -> Path:
    """Directory of the shipped presets: the package ``tendonlab._data.presets`` of an
    installed wheel (the repo's presets/ mapped into it), or presets/ of a source checkout."""
    try:
        import tendonlab._data.presets as shipped
        return Path(shipped.__path__[0])
    except ImportError:                     # running from a source tree that is not installed
        import tendonlab
        return Path(tendonlab.__file__).resolve().parent.parent / "presets"


def list_presets() -> list[Path]:
    """Paths of the shipped presets, sorted by name."""
    return sorted(presets_dir().glob("*.toml"))


def find_preset(name: str | os.PathLike) -> Path:
    """Path of a preset given by file path or by bare name (``"two_link"`` -> presets/two_link.toml)."""
    p = Path(name).expanduser()
    if p.is_file():
        return p.resolve()
    stem = p.stem if p.suffix == ".toml" else p.name
    if len(p.parts) == 1:
        cand = presets_dir() / f"{stem}.toml"
        if cand.is_file():
            return cand
    if p.suffix == ".toml" or len(p.parts) > 1:
        raise PresetError(p, "<file>", str(name), "preset file not found")
    avail = ", ".join(q.stem for q in list_presets())
    raise PresetError("<presets>", "name", str(name), f"no such preset (available: {avail})")


def load_preset(path_or_name: str | os.PathLike, **overrides: Any) -> Preset:
    """Load, override and validate a preset.

    ``path_or_name``: a TOML path or a bare preset name (see :func:`find_preset`).
    ``overrides``: dotted keys (``**{"gains.k": 2.0}``) or double underscores (``gains__k=2.0``);
    string values are parsed as TOML values, falling back to the plain string.
    Raises :class:`PresetError` naming file, key and value on any problem.
    """
    path = find_preset(path_or_name)
    try:
        source = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PresetError(path, "<file>", str(path), f"cannot read: {exc}") from None
    return _load_text(source, path, overrides)


def _load_text(source: str, path: Path, overrides: Mapping[str, Any]) -> Preset:
    try:
        raw = tomllib.loads(source)
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(path, "<toml>", path.name, f"invalid TOML: {exc}") from None
    items = _normalise_overrides(overrides)
    _apply_overrides(raw, items, path)
    return _build(raw, path, source, tuple(items))


# ---------------------------------------------------------------------------------------------
# Overrides
# ---------------------------------------------------------------------------------------------

_L = None  # a leaf of the schema
_SCHEMA: dict[str, Any] = {
    "name": _L, "description": _L, "urdf": _L, "joints": _L, "dt": _L, "duration": _L,
    "tendons": [{"name": _L, "rotor_joint": _L,
                 "crossings": [{"joint": _L, "radius": _L, "side": _L}],
                 "path": [{"link": _L, "xyz": _L}]}],
    "actuators": {"J": _L, "B": _L, "R_a": _L},
    "elasticity": {"law": _L, "K": _L, "k1": _L, "k3": _L, "pull_only": _L},
    "pretension": {"mode": _L, "lambda0": _L, "beta": _L},
    "trajectory": {"kind": _L, "offset": _L, "amplitude": _L, "omega": _L, "phase": _L,
                   "waypoints": _L, "segment_time": _L, "hold_time": _L},
    "initial": {"e0": _L, "qdot0": _L, "thetadot0": _L},
    "gains": {g: _L for g in GAIN_NAMES},
    "adaptation": {"Gamma": _L, "Gamma1": _L, "Gamma2": _L, "frozen": _L},
    "mismatch": {"link_percent": _L, "actuator_percent": _L, "payload_mass": _L},
}


def _plain(v: Any) -> Any:
    """Convert numpy / tuple / record values to plain TOML values."""
    if isinstance(v, _Record):
        if isinstance(v, Preset):
            raise TypeError("a Preset cannot be an override value")
        if isinstance(v, Elasticity):   # only the keys of its law (k1 = K, k3 = 0 are implied)
            keys = ("law",) + _LAW_KEYS.get(v.law, ("K", "k1", "k3")) + ("pull_only",)
            return {k: _plain(getattr(v, k)) for k in keys}
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)  # type: ignore[arg-type]
                if getattr(v, f.name) is not None}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    return v


def _parse_value(v: Any) -> Any:
    if isinstance(v, str):
        try:
            return tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError:
            return v
    return _plain(v)


def _normalise_overrides(overrides: Mapping[str, Any]) -> list[tuple[str, Any]]:
    out = []
    for key, value in overrides.items():
        key = str(key).replace("__", ".")
        try:
            out.append((key, _parse_value(value)))
        except TypeError as exc:
            raise PresetError("<overrides>", key, value, str(exc)) from None
    return out


def _apply_overrides(raw: dict[str, Any], items: list[tuple[str, Any]], file: Path) -> None:
    """Set each (dotted key, value) in ``raw`` in place, checking the key against the schema."""
    for key, value in items:
        comps = key.split(".")
        node: Any = raw
        schema: Any = _SCHEMA
        where: list[str] = []
        for i, c in enumerate(comps):
            last = i == len(comps) - 1
            if isinstance(schema, dict):
                if not isinstance(node, dict):
                    raise PresetError(file, ".".join(where), node, "expected a table")
                if c not in schema:
                    raise PresetError("<overrides>", key, value,
                                      f"unknown preset key (overriding {Path(file).name})")
                if last:
                    node[c] = value
                    break
                if c not in node:
                    if not isinstance(schema[c], dict):
                        raise PresetError("<overrides>", key, value,
                                          f"{'.'.join(where + [c])} is not set, so it cannot be indexed")
                    node[c] = {}
                node, schema = node[c], schema[c]
            elif isinstance(schema, list):
                if not isinstance(node, list):
                    raise PresetError(file, ".".join(where), node, "expected an array")
                if not c.isdigit() or int(c) >= len(node):
                    raise PresetError("<overrides>", key, value,
                                      f"{c!r} is not an index of {'.'.join(where)}, which has "
                                      f"{len(node)} entries (0-based)")
                if last:
                    node[int(c)] = value
                    break
                node, schema = node[int(c)], schema[0]
            else:
                raise PresetError("<overrides>", key, value,
                                  f"unknown preset key ({'.'.join(where)} is a value, not a table)")
            where.append(c)
    keys = {k for k, _ in items}
    # switching the law / kind drops the keys of the other law / kind
    for sect, sel, table in (("elasticity", "law", _LAW_KEYS), ("trajectory", "kind", _KIND_KEYS)):
        if f"{sect}.{sel}" in keys and isinstance(raw.get(sect), dict):
            chosen = raw[sect].get(sel)
            if chosen in table:
                for other, other_keys in table.items():
                    for k in other_keys:
                        if other != chosen and k not in table[chosen] and f"{sect}.{k}" not in keys:
                            raw[sect].pop(k, None)


# ---------------------------------------------------------------------------------------------
# URDF (parsed with xml.etree: fast, no pinocchio)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class UrdfInfo:
    """What validation needs from a URDF: link names, joints, mesh files."""

    path: Path
    links: frozenset[str]
    joints: dict[str, tuple[str, str, str]]    # name -> (type, parent link, child link)
    meshes: tuple[str, ...]                    # filename attributes of <mesh> elements

    def parent_joint(self, link: str) -> str | None:
        """Name of the joint whose child is ``link`` (None for the root)."""
        for name, (_, _, child) in self.joints.items():
            if child == link:
                return name
        return None


def parse_urdf(path: Path, file: Path | str | None = None) -> UrdfInfo:
    """Parse link / joint / mesh names of a URDF; errors are PresetErrors on key ``urdf``."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise PresetError(file, "urdf", str(path), f"not valid URDF XML: {exc}") from None
    except OSError as exc:
        raise PresetError(file, "urdf", str(path), f"cannot read URDF: {exc}") from None
    if root.tag != "robot":
        raise PresetError(file, "urdf", str(path), f"not a URDF: root element is <{root.tag}>, not <robot>")
    links = frozenset(el.get("name", "") for el in root.findall("link"))
    joints: dict[str, tuple[str, str, str]] = {}
    for el in root.findall("joint"):
        parent, child = el.find("parent"), el.find("child")
        joints[el.get("name", "")] = (el.get("type", ""),
                                      "" if parent is None else parent.get("link", ""),
                                      "" if child is None else child.get("link", ""))
    meshes = tuple(el.get("filename", "") for el in root.iter("mesh"))
    return UrdfInfo(Path(path), links, joints, meshes)


def _mesh_candidates(filename: str, urdf_dir: Path) -> list[Path]:
    """Where a URDF mesh reference may point (relative, file://, package://pkg/...)."""
    if filename.startswith("file://"):
        return [Path(filename[len("file://"):])]
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, sub = rest.partition("/")
        return [urdf_dir / sub, urdf_dir.parent / sub, urdf_dir / rest, urdf_dir.parent / rest]
    p = Path(filename)
    return [p] if p.is_absolute() else [urdf_dir / p]


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING = _Missing()


class _Ctx:
    """Raises PresetErrors for one file; marks values that came from an override."""

    def __init__(self, file: Path, override_keys: set[str]):
        self.file = file
        self.override_keys = override_keys

    def err(self, key: str, value: Any, reason: str) -> PresetError:
        for ok in self.override_keys:
            if ok == key or key.startswith(ok + ".") or ok.startswith(key + "."):
                reason += " (value set by an override)"
                break
        return PresetError(self.file, key, value, reason)

    # --- tables and keys
    def table(self, key: str, v: Any, allowed: Any, *, optional: bool = False) -> dict[str, Any]:
        if v is _MISSING:
            if optional:
                return {}
            raise self.err(key, v, "missing required table")
        if not isinstance(v, dict):
            raise self.err(key, v, "expected a table")
        for k in v:
            if k not in allowed:
                raise self.err(f"{key}.{k}" if key else k, v[k],
                               f"unknown key (allowed: {', '.join(allowed)})")
        return v

    def get(self, d: dict[str, Any], prefix: str, key: str, default: Any = _MISSING) -> Any:
        if key in d:
            return d[key]
        if default is _MISSING:
            raise self.err(_join(prefix, key), _MISSING, "missing required key")
        return default

    # --- scalars
    def number(self, key: str, v: Any, *, gt: float | None = None, ge: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, v, f"expected a number, got {_tname(v)}")
        x = float(v)
        if not math.isfinite(x):
            raise self.err(key, v, "must be finite")
        if gt is not None and not x > gt:
            raise self.err(key, v, f"must be > {gt:g}")
        if ge is not None and not x >= ge:
            raise self.err(key, v, f"must be >= {ge:g}")
        return x

    def string(self, key: str, v: Any, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(v, str):
            raise self.err(key, v, f"expected a string, got {_tname(v)}")
        if choices is not None and v not in choices:
            raise self.err(key, v, f"must be one of {', '.join(repr(c) for c in choices)}")
        return v

    def boolean(self, key: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise self.err(key, v, f"expected true or false, got {_tname(v)}")
        return v

    def array(self, key: str, v: Any) -> list:
        if not isinstance(v, list):
            raise self.err(key, v, f"expected an array, got {_tname(v)}")
        return v

    # --- vectors
    def vector(self, key: str, v: Any, length: int, what: str, *, scalar_ok: bool = False,
               gt: float | None = None, ge: float | None = None) -> np.ndarray:
        """Numeric list of ``length`` (or a scalar broadcast to it if ``scalar_ok``)."""
        if scalar_ok and isinstance(v, (int, float)) and not isinstance(v, bool):
            x = self.number(key, v, gt=gt, ge=ge)
            return _ro(np.full(length, x))
        if not isinstance(v, list):
            kind = "an array or a number" if scalar_ok else "an array"
            raise self.err(key, v, f"expected {kind} of length {length} ({what}), got {_tname(v)}")
        if len(v) != length:
            raise self.err(key, v, f"wrong length {len(v)}: expected {length} ({what})")
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise self.err(key, v, f"entry {i} is {_tname(x)}, expected a number")
            if not math.isfinite(float(x)):
                raise self.err(key, v, f"entry {i} must be finite")
            if gt is not None and not float(x) > gt:
                raise self.err(key, v, f"entry {i} must be > {gt:g}")
            if ge is not None and not float(x) >= ge:
                raise self.err(key, v, f"entry {i} must be >= {ge:g}")
        return _ro(v)


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _tname(v: Any) -> str:
    if v is _MISSING:
        return "nothing"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _build(raw: dict[str, Any], file: Path, source: str,
           overrides: tuple[tuple[str, Any], ...]) -> Preset:
    """Validate a raw TOML dict and build the Preset."""
    cx = _Ctx(file, {k for k, _ in overrides})
    raw = cx.table("", raw, _SCHEMA)
    S = _SCHEMA

    name = cx.string("name", cx.get(raw, "", "name"))
    description = cx.string("description", cx.get(raw, "", "description", ""))

    # --- URDF and its meshes
    urdf_str = cx.string("urdf", cx.get(raw, "", "urdf"))
    urdf = Path(urdf_str).expanduser()
    if not urdf.is_absolute():
        urdf = Path(file).resolve().parent / urdf
    urdf = Path(os.path.normpath(urdf))
    if not urdf.is_file():
        raise cx.err("urdf", urdf_str, f"URDF file not found: {urdf}")
    info = parse_urdf(urdf, file)
    for mesh in info.meshes:
        cands = _mesh_candidates(mesh, urdf.parent)
        if not any(c.is_file() for c in cands):
            raise cx.err("urdf", mesh, f"mesh file referenced by {urdf.name} not found "
                                       f"(looked for {', '.join(str(c) for c in cands)})")

    # --- arm joints (n)
    joints_v = cx.array("joints", cx.get(raw, "", "joints"))
    if not joints_v:
        raise cx.err("joints", joints_v, "needs at least one joint")
    joints = tuple(cx.string("joints", j) for j in joints_v)
    for j in joints:
        if j not in info.joints:
            arm = [k for k, (t, _, _) in info.joints.items() if t == "revolute"]
            raise cx.err("joints", j, f"joint not in {urdf.name} (its revolute joints: {', '.join(arm)})")
        if info.joints[j][0] != "revolute":
            raise cx.err("joints", j, f"joint of type {info.joints[j][0]!r} in {urdf.name}; "
                                      "arm joints must be 'revolute'")
    if len(set(joints)) != len(joints):
        raise cx.err("joints", joints_v, "duplicate joint names")
    _check_chain(cx, info, joints, joints_v)
    n = len(joints)

    dt = cx.number("dt", cx.get(raw, "", "dt"), gt=0.0)
    duration = cx.number("duration", cx.get(raw, "", "duration", DEFAULT_DURATION), gt=0.0)
    if dt > duration:
        raise cx.err("dt", raw["dt"], f"larger than duration = {duration:g} s")

    # --- tendons (m)
    tendons_v = cx.array("tendons", cx.get(raw, "", "tendons"))
    if not tendons_v:
        raise cx.err("tendons", tendons_v, "needs at least one [[tendons]] entry")
    tendons = []
    for i, tv in enumerate(tendons_v):
        pre = f"tendons.{i}"
        tv = cx.table(pre, tv, S["tendons"][0])
        tname = cx.string(f"{pre}.name", cx.get(tv, pre, "name"))
        rotor = cx.string(f"{pre}.rotor_joint", cx.get(tv, pre, "rotor_joint"))
        if rotor not in info.joints:
            raise cx.err(f"{pre}.rotor_joint", rotor, f"joint not in {urdf.name}")
        if info.joints[rotor][0] != "continuous":
            raise cx.err(f"{pre}.rotor_joint", rotor,
                         f"rotor joints must be 'continuous' in the URDF, not {info.joints[rotor][0]!r}")
        if rotor in joints:
            raise cx.err(f"{pre}.rotor_joint", rotor, "is one of the arm joints")
        cr_v = cx.array(f"{pre}.crossings", cx.get(tv, pre, "crossings"))
        if not cr_v:
            raise cx.err(f"{pre}.crossings", cr_v, "a tendon must cross at least one joint")
        crossings = []
        for k, c in enumerate(cr_v):
            cp = f"{pre}.crossings.{k}"
            c = cx.table(cp, c, S["tendons"][0]["crossings"][0])
            cj = cx.string(f"{cp}.joint", cx.get(c, cp, "joint"))
            if cj not in joints:
                where = "in the URDF but not" if cj in info.joints else f"not in {urdf.name} nor"
                raise cx.err(f"{cp}.joint", cj, f"joint {where} in joints = {list(joints)}")
            if any(x.joint == cj for x in crossings):
                raise cx.err(f"{cp}.joint", cj, "this tendon already crosses that joint")
            radius = cx.number(f"{cp}.radius", cx.get(c, cp, "radius"), gt=0.0)
            side = cx.get(c, cp, "side")
            if isinstance(side, bool) or not isinstance(side, int) or side not in (1, -1):
                raise cx.err(f"{cp}.side", side, "must be the integer 1 or -1")
            crossings.append(Crossing(cj, radius, int(side)))
        path_v = cx.array(f"{pre}.path", cx.get(tv, pre, "path", []))
        path = []
        for k, p in enumerate(path_v):
            pp = f"{pre}.path.{k}"
            p = cx.table(pp, p, S["tendons"][0]["path"][0])
            link = cx.string(f"{pp}.link", cx.get(p, pp, "link"))
            if link not in info.links:
                raise cx.err(f"{pp}.link", link, f"link not in {urdf.name}")
            xyz = cx.vector(f"{pp}.xyz", cx.get(p, pp, "xyz"), 3, "x, y, z [m]")
            path.append(PathPoint(link, xyz))
        tendons.append(Tendon(tname, rotor, tuple(crossings), tuple(path)))
    for i, td in enumerate(tendons):
        for k in range(i):
            if tendons[k].name == td.name:
                raise cx.err(f"tendons.{i}.name", td.name, f"duplicate tendon name (also tendons.{k})")
            if tendons[k].rotor_joint == td.rotor_joint:
                raise cx.err(f"tendons.{i}.rotor_joint", td.rotor_joint,
                             f"rotor already used by tendons.{k}")
    tendons_t = tuple(tendons)
    m = len(tendons_t)

    # routing: rank(J_j) = n (assumption A1), null vector N for the pretension (A2)
    from tendonlab.model.routing import Routing
    routing = Routing.from_tendons(joints, tendons_t, file=file)

    # --- actuators
    a = cx.table("actuators", cx.get(raw, "", "actuators"), S["actuators"])
    what = f"m = {m} tendons"
    actuators = Actuators(
        J=cx.vector("actuators.J", cx.get(a, "actuators", "J"), m, what, scalar_ok=True, gt=0.0),
        B=cx.vector("actuators.B", cx.get(a, "actuators", "B"), m, what, scalar_ok=True, ge=0.0),
        R_a=cx.vector("actuators.R_a", cx.get(a, "actuators", "R_a"), m, what, scalar_ok=True, gt=0.0))

    # --- elasticity
    el = cx.table("elasticity", cx.get(raw, "", "elasticity"), S["elasticity"])
    law = cx.string("elasticity.law", cx.get(el, "elasticity", "law"), LAWS)
    for other, keys in _LAW_KEYS.items():
        for k in keys:
            if other != law and k in el and k not in _LAW_KEYS[law]:
                raise cx.err(f"elasticity.{k}", el[k], f"not used by law = {law!r} (only by {other!r})")
    if law == "linear":
        K = cx.number("elasticity.K", cx.get(el, "elasticity", "K"), gt=0.0)
        k1, k3 = K, 0.0
    else:
        k1 = cx.number("elasticity.k1", cx.get(el, "elasticity", "k1"), gt=0.0)
        k3 = cx.number("elasticity.k3", cx.get(el, "elasticity", "k3"), ge=0.0)
        K = k1
    pull_only = cx.boolean("elasticity.pull_only", cx.get(el, "elasticity", "pull_only", False))
    elasticity = Elasticity(law, K, k1, k3, pull_only)

    # --- pretension
    pt = cx.table("pretension", raw.get("pretension", _MISSING), S["pretension"], optional=True)
    d_mode, d_l0, d_beta = DEFAULT_PRETENSION
    mode = cx.string("pretension.mode", cx.get(pt, "pretension", "mode", d_mode), PRETENSION_MODES)
    pretension = Pretension(
        mode,
        cx.number("pretension.lambda0", cx.get(pt, "pretension", "lambda0", d_l0), ge=0.0),
        cx.number("pretension.beta", cx.get(pt, "pretension", "beta", d_beta), gt=0.0))
    if mode != "none" and routing.N is None:
        raise cx.err("pretension.mode", mode,
                     "needs a null vector N > 0 of J_j^T (assumption A2), which this routing "
                     "does not have; use mode = 'none'")

    # --- trajectory
    tr = cx.table("trajectory", cx.get(raw, "", "trajectory"), S["trajectory"])
    kind = cx.string("trajectory.kind", cx.get(tr, "trajectory", "kind"), TRAJECTORY_KINDS)
    for other, keys in _KIND_KEYS.items():
        for k in keys:
            if other != kind and k in tr:
                raise cx.err(f"trajectory.{k}", tr[k], f"not used by kind = {kind!r} (only by {other!r})")
    wj = f"n = {n} joints"
    if kind == "sinusoid":
        trajectory = Trajectory(
            kind,
            offset=cx.vector("trajectory.offset", cx.get(tr, "trajectory", "offset"), n, wj),
            amplitude=cx.vector("trajectory.amplitude", cx.get(tr, "trajectory", "amplitude"), n, wj),
            omega=cx.vector("trajectory.omega", cx.get(tr, "trajectory", "omega"), n, wj, ge=0.0),
            phase=cx.vector("trajectory.phase", cx.get(tr, "trajectory", "phase", [0.0] * n), n, wj))
    else:
        wp_v = cx.array("trajectory.waypoints", cx.get(tr, "trajectory", "waypoints"))
        if not wp_v:
            raise cx.err("trajectory.waypoints", wp_v, "needs at least one waypoint")
        rows = [cx.vector(f"trajectory.waypoints.{k}", w, n, wj) for k, w in enumerate(wp_v)]
        trajectory = Trajectory(
            kind,
            waypoints=_ro(np.stack(rows)),
            segment_time=cx.number("trajectory.segment_time",
                                   cx.get(tr, "trajectory", "segment_time"), gt=0.0),
            hold_time=cx.number("trajectory.hold_time", cx.get(tr, "trajectory", "hold_time"), ge=0.0))

    # --- initial condition
    ini = cx.table("initial", raw.get("initial", _MISSING), S["initial"], optional=True)
    initial = Initial(
        e0=cx.vector("initial.e0", cx.get(ini, "initial", "e0", [0.0] * n), n, wj),
        qdot0=cx.vector("initial.qdot0", cx.get(ini, "initial", "qdot0", [0.0] * n), n, wj),
        thetadot0=cx.vector("initial.thetadot0", cx.get(ini, "initial", "thetadot0", 0.0), m, what,
                            scalar_ok=True))

    # --- gains, adaptation, mismatch
    g = cx.table("gains", cx.get(raw, "", "gains"), S["gains"])
    gains = Gains(**{k: cx.number(f"gains.{k}", cx.get(g, "gains", k), gt=0.0) for k in GAIN_NAMES})
    ad = cx.table("adaptation", cx.get(raw, "", "adaptation"), S["adaptation"])
    adaptation = Adaptation(
        *(cx.number(f"adaptation.{k}", cx.get(ad, "adaptation", k), gt=0.0)
          for k in ("Gamma", "Gamma1", "Gamma2")),
        frozen=cx.boolean("adaptation.frozen", cx.get(ad, "adaptation", "frozen", False)))
    mm = cx.table("mismatch", raw.get("mismatch", _MISSING), S["mismatch"], optional=True)
    mismatch = Mismatch(
        link_percent=cx.number("mismatch.link_percent", cx.get(mm, "mismatch", "link_percent", 0.0), gt=-100.0),
        actuator_percent=cx.number("mismatch.actuator_percent",
                                   cx.get(mm, "mismatch", "actuator_percent", 0.0), gt=-100.0),
        payload_mass=cx.number("mismatch.payload_mass", cx.get(mm, "mismatch", "payload_mass", 0.0), ge=0.0))

    preset = Preset(name=name, description=description, file=Path(file), source=source, urdf=urdf,
                    joints=joints, dt=dt, duration=duration, tendons=tendons_t, actuators=actuators,
                    elasticity=elasticity, pretension=pretension, trajectory=trajectory,
                    initial=initial, gains=gains, adaptation=adaptation, mismatch=mismatch,
                    overrides=tuple(overrides))
    preset.__dict__["routing"] = routing   # prime the cached property (built from the same tendons)
    return preset


def _check_chain(cx: _Ctx, info: UrdfInfo, joints: tuple[str, ...], joints_v: list) -> None:
    """The arm joints must form a serial chain in the given order (fixed joints in between are fine)."""
    movable = {k for k, (t, _, _) in info.joints.items() if t != "fixed"}
    for idx, j in enumerate(joints):
        # walk up from the parent link of j to the first movable joint above it
        link, seen, above = info.joints[j][1], set(), None
        while link not in seen:
            seen.add(link)
            pj = info.parent_joint(link)
            if pj is None:
                break
            if pj in movable:
                above = pj
                break
            link = info.joints[pj][1]
        expected = joints[idx - 1] if idx > 0 else None
        if above != expected:
            if expected is None:
                reason = f"{j!r} is not the first joint of the chain (joint {above!r} is above it)"
            else:
                reason = (f"joints must be a serial chain in order, but {j!r} does not follow {expected!r} "
                          f"(the movable joint above it is {above or 'none'})")
            raise cx.err("joints", joints_v, reason)
