"""Presets: shipped files load, round-trip through TOML, overrides, and every class of bad input
raises a PresetError naming the file, the key and the value."""
import dataclasses
import pickle
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from tendonlab.errors import PresetError
from tendonlab.presets import (Preset, find_preset, list_presets, load_preset, parse_urdf,
                               presets_dir)

PRESETS = list_presets()
IDS = [p.stem for p in PRESETS]
SHIPPED = {"one_link", "two_link", "two_link_sec9", "two_link_stiffening", "two_link_p2p", "three_link"}


# ------------------------------------------------------------------------------------- shipped

def test_shipped_presets_present():
    assert SHIPPED <= {p.stem for p in PRESETS}
    assert presets_dir() == PRESETS[0].parent


@pytest.mark.parametrize("path", PRESETS, ids=IDS)
def test_shipped_preset_loads(path):
    p = load_preset(path)
    assert isinstance(p, Preset) and p.file == path and p.source == path.read_text()
    assert p.urdf.is_absolute() and p.urdf.is_file()
    assert p.m >= p.n + 1 and len(p.tendons) == p.m
    for arr, shape in ((p.actuators.J, (p.m,)), (p.actuators.B, (p.m,)), (p.actuators.R_a, (p.m,)),
                       (p.initial.e0, (p.n,)), (p.initial.qdot0, (p.n,)),
                       (p.initial.thetadot0, (p.m,))):
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.shape == shape
        assert not arr.flags.writeable
    info = parse_urdf(p.urdf)
    for td in p.tendons:
        assert info.joints[td.rotor_joint][0] == "continuous"
        assert len(td.path) >= 2 and all(pt.link in info.links for pt in td.path)
    # every key of a shipped file is explicit: the file's tables hold what to_dict writes
    raw = tomllib.loads(path.read_text())
    full = p.to_dict()
    for sect, val in full.items():
        assert sect in raw, sect
        if isinstance(val, dict):
            assert set(raw[sect]) == set(val), sect


def test_two_link_default_values():
    p = load_preset("two_link")
    assert p.joints == ("shoulder", "elbow") and p.n == 2 and p.m == 3
    assert [t.rotor_joint for t in p.tendons] == ["rotor_1", "rotor_2", "rotor_3"]
    np.testing.assert_array_equal(p.actuators.J, [1e-3] * 3)
    np.testing.assert_array_equal(p.actuators.R_a, [0.01] * 3)
    assert p.elasticity.law == "linear" and p.elasticity.K == 2e4 and p.elasticity.k1 == 2e4
    assert p.elasticity.k3 == 0.0 and not p.elasticity.pull_only
    assert p.pretension.mode == "smooth" and p.pretension.lambda0 == 20.0
    assert p.trajectory.kind == "sinusoid" and p.trajectory.waypoints is None
    np.testing.assert_array_equal(p.initial.e0, [0.05, -0.05])
    assert (p.mismatch.link_percent, p.mismatch.actuator_percent) == (30.0, 20.0)


def test_sec9_preset_is_the_derivation_rig():
    p = load_preset("two_link_sec9")
    np.testing.assert_array_equal(p.actuators.J, [1e-4] * 3)
    np.testing.assert_array_equal(p.actuators.B, [1e-3] * 3)
    np.testing.assert_array_equal(p.actuators.R_a, [0.01] * 3)
    assert p.elasticity.K == 2e4 and p.dt == 1e-4 and p.duration == 20.0
    g = p.gains
    assert (g.alpha1, g.alpha2, g.alpha3, g.k, g.Ks, g.kf1, g.kf2, g.kf, g.kL, g.Jbar) == \
        (5.0, 10.0, 5.0, 1.5, 10.0, 1000.0, 2.5e5, 1.0, 1.0, 1.2e-4)
    assert all(getattr(g, f"kn{i}") == 2.0 for i in range(1, 7))
    assert (p.adaptation.Gamma, p.adaptation.Gamma1, p.adaptation.Gamma2) == (0.1, 1e-7, 1.0)
    assert (p.pretension.mode, p.pretension.lambda0, p.pretension.beta) == ("smooth", 20.0, 0.5)
    t = p.trajectory
    np.testing.assert_array_equal(t.offset, [-0.8, 0.6])
    np.testing.assert_array_equal(t.amplitude, [0.5, 0.4])
    np.testing.assert_array_equal(t.omega, [1.0, 1.6])
    np.testing.assert_array_equal(t.phase, [0.0, 0.3])
    np.testing.assert_array_equal(p.initial.e0, [0.05, -0.05])
    assert (p.mismatch.link_percent, p.mismatch.actuator_percent) == (30.0, 20.0)
    np.testing.assert_array_equal(p.routing.J_j, 0.02 * np.array([[1, 0], [-1, 1], [0, -1]]))


def test_variants():
    s = load_preset("two_link_stiffening").elasticity
    assert (s.law, s.k1, s.k3, s.K) == ("stiffening", 2e4, 2e7, 2e4)
    t = load_preset("two_link_p2p").trajectory
    assert t.kind == "point_to_point" and t.waypoints.shape == (3, 2) and t.offset is None
    assert load_preset("one_link").n == 1 and load_preset("three_link").m == 4


def test_frozen_and_read_only():
    p = load_preset("two_link")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.dt = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.actuators.J[0] = 1.0


# ---------------------------------------------------------------------------------- round trip

@pytest.mark.parametrize("path", PRESETS, ids=IDS)
def test_to_toml_round_trip(path, tmp_path):
    p = load_preset(path)
    f = tmp_path / "elsewhere" / "copy.toml"
    f.parent.mkdir()
    f.write_text(p.to_toml())                    # absolute URDF path: resolves from anywhere
    q = load_preset(f)
    assert q == p
    for fld in dataclasses.fields(Preset):       # field by field, explicitly
        if fld.compare:
            assert getattr(q, fld.name) == getattr(p, fld.name) or \
                np.array_equal(getattr(q, fld.name), getattr(p, fld.name)), fld.name
    # relative URDF path when written next to the original
    rel = tomllib.loads(p.to_toml(relative_to=path.parent))["urdf"]
    assert not Path(rel).is_absolute() and (path.parent / rel).resolve() == p.urdf
    # save() writes the URDF path relative to the target file
    g = p.save(tmp_path / "saved.toml")
    assert not Path(tomllib.loads(g.read_text())["urdf"]).is_absolute()
    assert load_preset(g) == p


def test_equality_detects_differences():
    p = load_preset("two_link")
    assert p != p.replace(**{"gains.k": 1.6})
    assert p != p.replace(**{"trajectory.offset": [-0.8, 0.61]})
    assert p == p.replace()


# ----------------------------------------------------------------------------------- overrides

def test_overrides_dotted_and_dunder_and_string_parsing():
    p = load_preset("two_link", **{"gains.k": "2.5", "trajectory__omega": "[1, 2.5]",
                                   "pretension.mode": "constant", "adaptation.frozen": "true",
                                   "actuators.J": 0.02, "tendons.1.crossings.0.radius": "0.03"})
    assert p.gains.k == 2.5
    np.testing.assert_array_equal(p.trajectory.omega, [1.0, 2.5])
    assert p.pretension.mode == "constant"                   # plain string fallback
    assert p.adaptation.frozen is True
    np.testing.assert_array_equal(p.actuators.J, [0.02] * 3)  # scalar broadcast to m
    assert p.tendons[1].crossings[0].radius == 0.03
    assert dict(p.overrides)["gains.k"] == 2.5
    assert p.source == find_preset("two_link").read_text()  # source is the file text


def test_override_of_missing_optional_section(tmp_path):
    raw = _raw("two_link")
    del raw["initial"], raw["mismatch"], raw["pretension"]
    f = _write(tmp_path, raw)
    p = load_preset(f, **{"initial.e0": [0.1, 0.2], "mismatch.payload_mass": 0.5})
    np.testing.assert_array_equal(p.initial.e0, [0.1, 0.2])
    assert p.mismatch.payload_mass == 0.5 and p.mismatch.link_percent == 0.0


def test_replace():
    p = load_preset("two_link")
    q = p.replace(gains__k=3.0, dt="1e-4")
    assert (q.gains.k, q.dt) == (3.0, 1e-4) and (p.gains.k, p.dt) == (1.5, 2.5e-4)
    assert q.file == p.file and q.source == p.source
    r = q.replace(**{"gains.Ks": 12})
    assert r.gains.Ks == 12.0 and r.gains.k == 3.0 and len(r.overrides) == 3


def test_switch_law_and_kind_by_override():
    p = load_preset("two_link", **{"elasticity.law": "stiffening", "elasticity.k1": "3e4",
                                   "elasticity.k3": "1e7"})
    assert (p.elasticity.law, p.elasticity.k1, p.elasticity.k3) == ("stiffening", 3e4, 1e7)
    q = load_preset("two_link_stiffening", **{"elasticity.law": "linear", "elasticity.K": 1e4})
    assert (q.elasticity.law, q.elasticity.K, q.elasticity.k3) == ("linear", 1e4, 0.0)
    r = p.replace(**{"trajectory.kind": "point_to_point", "trajectory.waypoints": [[0, 0], [0.5, 0.5]],
                     "trajectory.segment_time": 1.0, "trajectory.hold_time": 0.0})
    assert r.trajectory.kind == "point_to_point" and r.trajectory.omega is None
    # switching without the new law's keys: missing required key
    with _raises("two_link.toml", "elasticity.k1", "<missing>"):
        load_preset("two_link", **{"elasticity.law": "stiffening"})


def test_replace_with_a_record_value():
    p = load_preset("two_link")
    t = dataclasses.replace(p.trajectory, amplitude=np.array([0.1, 0.2]))
    q = p.replace(trajectory=t)
    np.testing.assert_array_equal(q.trajectory.amplitude, [0.1, 0.2])
    s = load_preset("two_link_stiffening")
    assert p.replace(elasticity=s.elasticity).elasticity == s.elasticity
    assert s.replace(elasticity=p.elasticity).elasticity == p.elasticity
    assert p.replace(actuators=s.actuators, gains=s.gains) == p


def test_pickle_keeps_arrays_read_only():
    p = load_preset("two_link")
    q = pickle.loads(pickle.dumps(p))
    assert q == p and q.file == p.file
    assert not q.actuators.J.flags.writeable and not q.routing.P.flags.writeable


def test_loading_presets_does_not_import_pinocchio():
    code = ("import sys, tendonlab.presets as tp, tendonlab.trajectory; tp.load_preset('two_link'); "
            "print('pinocchio' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("key", ["gains.kz", "gains__kz", "foo", "gains.k.x", "tendons.7.name",
                                 "tendons.x.name"])
def test_unknown_override_key(key):
    with pytest.raises(PresetError) as ei:
        load_preset("two_link", **{key: 1.0})
    e = ei.value
    assert e.file == "<overrides>" and e.key == key.replace("__", ".")
    assert key.replace("__", ".") in str(e) and "1.0" in str(e)


def test_bad_override_value_names_the_override():
    with _raises("two_link.toml", "gains.k", "-2.0") as ei:
        load_preset("two_link", **{"gains.k": "-2.0"})
    assert "override" in str(ei.value)


# ---------------------------------------------------------------------------------- bad input

def _raw(name):
    path = find_preset(name)
    raw = tomllib.loads(path.read_text())
    raw["urdf"] = str((path.parent / raw["urdf"]).resolve())
    return raw


def _write(tmp_path, raw, name="bad.toml"):
    f = tmp_path / name
    f.write_text(tomli_w.dumps(raw))
    return f


class _raises:
    """pytest.raises(PresetError) that also checks file, key and value appear in the message."""

    def __init__(self, file, key, value):
        self.file, self.key, self.value = str(file), key, value
        self._cm = pytest.raises(PresetError)

    def __enter__(self):
        self._ei = self._cm.__enter__()
        return self._ei

    def __exit__(self, *exc):
        out = self._cm.__exit__(*exc)
        msg = str(self._ei.value)
        assert self.file in msg, msg
        assert self.key in msg and self._ei.value.key == self.key, msg
        assert self.value in msg, msg
        assert "\n" not in msg
        return out


def _set(path, value):
    def mutate(raw):
        node = raw
        for c in path[:-1]:
            node = node[c]
        node[path[-1]] = value
    return mutate


def _del(path):
    def mutate(raw):
        node = raw
        for c in path[:-1]:
            node = node[c]
        del node[path[-1]]
    return mutate


def _rank_deficient(raw):   # nobody crosses the elbow: rank(J_j) = 1 < n = 2
    for t, side in zip(raw["tendons"], (1, -1, 1)):
        t["crossings"] = [{"joint": "shoulder", "radius": 0.02, "side": side}]


def _square_routing(raw):   # 2 tendons on 2 joints: rank 2 but no null vector for the pretension
    raw["tendons"] = raw["tendons"][:2]
    raw["tendons"][1]["crossings"] = [{"joint": "elbow", "radius": 0.02, "side": 1}]
    raw["actuators"] = {"J": 0.01, "B": 0.02, "R_a": 0.01}
    raw["initial"]["thetadot0"] = 0.0


BAD = [
    # (id, mutation, key, value text in the message)
    ("unknown-top-key", _set(["foo"], 1), "foo", "1"),
    ("unknown-key", _set(["gains", "kx"], 1.0), "gains.kx", "1.0"),
    ("unknown-tendon-key", _set(["tendons", 0, "colour"], "red"), "tendons.0.colour", "'red'"),
    ("wrong-type-number", _set(["dt"], "fast"), "dt", "'fast'"),
    ("wrong-type-bool", _set(["adaptation", "frozen"], 1), "adaptation.frozen", "1"),
    ("wrong-type-string", _set(["joints"], "shoulder"), "joints", "'shoulder'"),
    ("wrong-type-table", _set(["gains"], 3.0), "gains", "3.0"),
    ("wrong-type-entry", _set(["initial", "e0"], [0.1, "x"]), "initial.e0", "'x'"),
    ("wrong-length-n", _set(["trajectory", "offset"], [0.1, 0.2, 0.3]), "trajectory.offset", "[0.1, 0.2, 0.3]"),
    ("wrong-length-m", _set(["actuators", "J"], [0.01, 0.01]), "actuators.J", "[0.01, 0.01]"),
    ("wrong-length-xyz", _set(["tendons", 0, "path", 0, "xyz"], [0.0, 0.1]), "tendons.0.path.0.xyz", "[0.0, 0.1]"),
    ("non-positive-gain", _set(["gains", "k"], -1.5), "gains.k", "-1.5"),
    ("zero-gain", _set(["gains", "kf2"], 0.0), "gains.kf2", "0.0"),
    ("non-positive-adaptation", _set(["adaptation", "Gamma1"], 0), "adaptation.Gamma1", "0"),
    ("non-positive-dt", _set(["dt"], 0.0), "dt", "0.0"),
    ("negative-dt", _set(["dt"], -1e-4), "dt", "-0.0001"),
    ("nan-dt", _set(["dt"], float("nan")), "dt", "nan"),
    ("non-positive-J", _set(["actuators", "J"], [0.01, 0.0, 0.01]), "actuators.J", "[0.01, 0.0, 0.01]"),
    ("negative-B", _set(["actuators", "B"], -0.1), "actuators.B", "-0.1"),
    ("non-positive-K", _set(["elasticity", "K"], 0.0), "elasticity.K", "0.0"),
    ("negative-payload", _set(["mismatch", "payload_mass"], -1.0), "mismatch.payload_mass", "-1.0"),
    ("bad-law", _set(["elasticity", "law"], "quadratic"), "elasticity.law", "'quadratic'"),
    ("bad-mode", _set(["pretension", "mode"], "big"), "pretension.mode", "'big'"),
    ("bad-kind", _set(["trajectory", "kind"], "circle"), "trajectory.kind", "'circle'"),
    ("bad-side", _set(["tendons", 1, "crossings", 0, "side"], 2), "tendons.1.crossings.0.side", "2"),
    ("bad-radius", _set(["tendons", 1, "crossings", 1, "radius"], 0.0), "tendons.1.crossings.1.radius", "0.0"),
    ("key-of-other-law", _set(["elasticity", "k3"], 5e7), "elasticity.k3", "50000000.0"),
    ("key-of-other-kind", _set(["trajectory", "waypoints"], [[0, 0]]), "trajectory.waypoints", "[[0, 0]]"),
    ("missing-gain", _del(["gains", "Jbar"]), "gains.Jbar", "<missing>"),
    ("missing-dt", _del(["dt"]), "dt", "<missing>"),
    ("missing-table", _del(["gains"]), "gains", "<missing>"),
    ("missing-K", _del(["elasticity", "K"]), "elasticity.K", "<missing>"),
    ("joint-not-in-urdf", _set(["joints"], ["shoulder", "wrist"]), "joints", "'wrist'"),
    ("joints-out-of-order", _set(["joints"], ["elbow", "shoulder"]), "joints", "['elbow', 'shoulder']"),
    ("joint-is-a-rotor", _set(["joints"], ["shoulder", "rotor_1"]), "joints", "'rotor_1'"),
    ("joint-is-fixed", _set(["joints"], ["shoulder", "ee_joint"]), "joints", "'ee_joint'"),
    ("crossing-not-in-joints", _set(["tendons", 0, "crossings", 0, "joint"], "knee"),
     "tendons.0.crossings.0.joint", "'knee'"),
    ("rotor-not-in-urdf", _set(["tendons", 1, "rotor_joint"], "rotor_9"), "tendons.1.rotor_joint", "'rotor_9'"),
    ("rotor-not-continuous", _set(["tendons", 1, "rotor_joint"], "elbow"), "tendons.1.rotor_joint", "'elbow'"),
    ("rotor-used-twice", _set(["tendons", 2, "rotor_joint"], "rotor_1"), "tendons.2.rotor_joint", "'rotor_1'"),
    ("duplicate-tendon-name", _set(["tendons", 2, "name"], "t1"), "tendons.2.name", "'t1'"),
    ("path-link-not-in-urdf", _set(["tendons", 0, "path", 1, "link"], "forearm"),
     "tendons.0.path.1.link", "'forearm'"),
    ("missing-urdf", _set(["urdf"], "no_such_arm.urdf"), "urdf", "'no_such_arm.urdf'"),
    ("rank-deficient", _rank_deficient, "tendons", "[[0.02, 0.0], [-0.02, 0.0], [0.02, 0.0]]"),
    ("no-null-vector", _square_routing, "pretension.mode", "'smooth'"),
]


@pytest.mark.parametrize("mutate,key,value", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_raises_preset_error(tmp_path, mutate, key, value):
    raw = _raw("two_link")
    mutate(raw)
    f = _write(tmp_path, raw)
    with _raises(f, key, value):
        load_preset(f)


def test_missing_mesh(tmp_path):
    src = find_preset("two_link")
    urdf = (src.parent / tomllib.loads(src.read_text())["urdf"]).resolve()
    text = urdf.read_text().replace(
        '<visual name="link1_body">',
        '<visual name="link1_mesh"><geometry><mesh filename="meshes/link1.stl"/></geometry></visual>\n'
        '    <visual name="link1_body">')
    (tmp_path / "arm.urdf").write_text(text)
    raw = _raw("two_link")
    raw["urdf"] = "arm.urdf"                         # relative to the preset file
    f = _write(tmp_path, raw)
    with _raises(f, "urdf", "'meshes/link1.stl'"):
        load_preset(f)
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "link1.stl").write_text("solid x\nendsolid x\n")
    assert load_preset(f).urdf == tmp_path / "arm.urdf"


def test_invalid_toml_and_urdf(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text("name = \n")
    with pytest.raises(PresetError, match="invalid TOML") as ei:
        load_preset(f)
    assert str(f) in str(ei.value)
    (tmp_path / "junk.urdf").write_text("<robot><link name='a'></robot>")
    raw = _raw("two_link")
    raw["urdf"] = "junk.urdf"
    g = _write(tmp_path, raw)
    with pytest.raises(PresetError, match="not valid URDF XML") as ei:
        load_preset(g)
    assert str(g) in str(ei.value) and ei.value.key == "urdf"


def test_defaults_of_optional_entries(tmp_path):
    raw = _raw("two_link")
    for k in ("initial", "pretension", "mismatch", "description", "duration"):
        del raw[k]
    del raw["adaptation"]["frozen"], raw["elasticity"]["pull_only"], raw["trajectory"]["phase"]
    for t in raw["tendons"]:
        del t["path"]
    p = load_preset(_write(tmp_path, raw))
    assert p.description == "" and p.duration == 20.0
    assert (p.pretension.mode, p.pretension.lambda0, p.pretension.beta) == ("smooth", 20.0, 0.5)
    np.testing.assert_array_equal(p.initial.e0, [0.0, 0.0])
    np.testing.assert_array_equal(p.initial.thetadot0, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p.trajectory.phase, [0.0, 0.0])
    assert p.mismatch == type(p.mismatch)(0.0, 0.0, 0.0)
    assert p.adaptation.frozen is False and p.elasticity.pull_only is False
    assert all(t.path == () for t in p.tendons)


def test_find_preset():
    assert find_preset("two_link") == presets_dir() / "two_link.toml"
    assert find_preset("two_link.toml") == presets_dir() / "two_link.toml"
    with pytest.raises(PresetError, match="no such preset") as ei:
        find_preset("no_such_preset")
    assert "two_link" in str(ei.value)                 # lists what is available
    with pytest.raises(PresetError, match="not found"):
        load_preset("/nonexistent/dir/x.toml")


# -------------------------------------------------------------------------------------- assets

ARMS = {  # URDF: (arm joints, lengths [m], masses [kg], number of rotors)
    "one_link": (["shoulder"], [0.3], [1.0], 2),
    "two_link": (["shoulder", "elbow"], [0.3, 0.25], [1.0, 0.6], 3),
    "three_link": (["shoulder", "elbow", "wrist"], [0.3, 0.25, 0.2], [1.0, 0.6, 0.4], 4),
}


@pytest.mark.parametrize("name", sorted(ARMS))
def test_urdf_assets_load_with_true_inertias(name):
    pin = pytest.importorskip("pinocchio")
    yourdfpy = pytest.importorskip("yourdfpy")
    from tendonlab.presets import presets_dir
    path = presets_dir().parent / "assets" / f"{name}.urdf"      # clone and wheel alike
    joints, lengths, masses, m = ARMS[name]
    n = len(joints)
    model = pin.buildModelFromUrdf(str(path))
    # continuous rotor joints are unbounded revolute joints in pinocchio: nq = 2, nv = 1 each
    assert model.njoints - 1 == n + m and model.nv == n + m and model.nq == n + 2 * m
    assert {f"rotor_{i}" for i in range(1, m + 1)} | set(joints) == set(list(model.names)[1:])
    assert model.existFrame("ee")
    r = 0.02
    for j, L, mass in zip(joints, lengths, masses):
        jid = model.getJointId(j)
        inertia = model.inertias[jid]
        assert inertia.mass == pytest.approx(mass, rel=1e-14)
        np.testing.assert_allclose(inertia.lever, [L / 2, 0.0, 0.0], atol=1e-15)
        Iyy = mass * (3 * r**2 + L**2) / 12
        np.testing.assert_allclose(inertia.inertia, np.diag([mass * r**2 / 2, Iyy, Iyy]), rtol=1e-13, atol=0)
        # revolute about -y, so that q > 0 lifts the link (the derivation's sign convention)
        assert model.joints[jid].shortname() == "JointModelRevoluteUnaligned"
        np.testing.assert_allclose(model.joints[jid].extract().axis, [0.0, -1.0, 0.0])
        assert model.damping[model.joints[jid].idx_v] == 0.05              # F_d [N m s]
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    np.testing.assert_allclose(data.oMf[model.getFrameId("ee")].translation, [sum(lengths), 0.0, 0.5],
                               atol=1e-12)
    urdf = yourdfpy.URDF.load(str(path))
    assert set(urdf.actuated_joint_names) == set(model.names[1:])
    assert {"base", "ee"} | {f"link{k + 1}" for k in range(n)} <= set(urdf.link_map)
    assert len(urdf.scene.geometry) > 0
