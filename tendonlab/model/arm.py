"""The link side of the plant, eq. (1): a serial revolute arm built from a URDF with Pinocchio.

    M(q) qdd + C(q, qd) qd + F_d qd + G(q) = tau        (tau = -J_j^T f_t(l) in the plant)
    Y(q, qd, qdd) phi_r = M qdd + C qd + F_d qd + G     (linear parametrisation)

The regressor is Y = [Y_pin, diag(qd)] with Y_pin = pin.computeJointTorqueRegressor, and
phi_r = [pi_1, ..., pi_n, F_d,11, ..., F_d,nn] with pi_j = model.inertias[j].toDynamicParameters()
= [m, m c_x, m c_y, m c_z, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] (inertia about the joint origin, in
the joint frame; 11 n parameters in all).

Pinocchio is the reference implementation (and is used to build the model); the numba plant
(:mod:`tendonlab.plant`) takes the flat arrays of :meth:`Arm.chain`.
"""
from __future__ import annotations

from collections import namedtuple
from pathlib import Path

import numpy as np
import pinocchio as pin

from tendonlab.errors import ModelError

#: Contiguous float64 arrays describing a serial revolute chain for :func:`tendonlab.plant.link_accel`.
#: Joint i (0-based) moves body i; its parent is body i-1 (i = 0: the world).
#:   rot      (n, 3, 3)  rotation of joint frame i (at q_i = 0) in the frame of joint i-1 (jointPlacements)
#:   trans    (n, 3)     origin of joint frame i in the frame of joint i-1 [m]
#:   axis     (n, 3)     unit joint axis in joint frame i
#:   mass     (n,)       body mass [kg] (locked sub-bodies and the payload included)
#:   com      (n, 3)     centre of mass in joint frame i [m]
#:   inertia  (n, 3, 3)  rotational inertia about the com, joint frame axes [kg m^2]
#:   gravity  (3,)       gravity in the world frame [m/s^2]
#:   damping  (n,)       viscous joint friction F_d (diagonal) [N m s/rad]
#:   work_vec (n, 12, 3) scratch of link_accel (layout in tendonlab.plant); every chain() call makes
#:   work_mat (n, n + 2) fresh ones: do not share one ChainArrays between threads
ChainArrays = namedtuple(
    "ChainArrays",
    ["rot", "trans", "axis", "mass", "com", "inertia", "gravity", "damping", "work_vec", "work_mat"],
)

N_WORK_VEC = 12  # vectors of scratch per joint in ChainArrays.work_vec

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def _joint_axis(joint) -> np.ndarray | None:
    """Unit axis of a (bounded) revolute joint in its own frame, or None if not revolute."""
    name = joint.shortname()
    if name in _AXES:
        return np.array(_AXES[name])
    if name == "JointModelRevoluteUnaligned":
        axis = np.array(joint.extract().axis, dtype=float)
        return axis / np.linalg.norm(axis)
    return None


class Arm:
    """Serial revolute arm from a URDF; Pinocchio model, regressor, phi_r and numba chain arrays.

    Parameters
    ----------
    urdf_path : path of the URDF.
    joint_names : the arm joints, base to tip (n). Every other movable joint (the actuator
        rotors, visual only) is locked at q = 0.
    payload_mass : [kg] point mass at the end-effector frame, added to the true ``model`` only
        (``nominal_model`` is without it; the regressor is shared, only phi_r changes).

    Attributes: ``n``, ``joint_names``, ``model`` (true), ``nominal_model``, ``full_model`` (the
    URDF's model before locking, for drawing), ``damping`` (n,) F_d, ``ee_frame``, ``payload_mass``.
    """

    def __init__(self, urdf_path, joint_names, payload_mass: float = 0.0):
        urdf_path = Path(urdf_path)
        if not urdf_path.is_file():
            raise ModelError(f"URDF file not found: {urdf_path}")
        try:
            full = pin.buildModelFromUrdf(str(urdf_path))
        except Exception as exc:  # pinocchio raises ValueError / RuntimeError for bad XML
            raise ModelError(f"{urdf_path}: cannot build a Pinocchio model: {exc}") from exc
        self.urdf_path = urdf_path
        self.full_model = full
        self.joint_names = tuple(joint_names)
        self.n = n = len(self.joint_names)
        if n == 0:
            raise ModelError(f"{urdf_path}: no arm joints given")
        if len(set(self.joint_names)) != n:
            raise ModelError(f"{urdf_path}: arm joint names repeat: {list(self.joint_names)}")
        movable = list(full.names)[1:]
        for name in self.joint_names:
            if not full.existJointName(name):
                raise ModelError(
                    f"{urdf_path}: joint {name!r} not found (movable joints: {movable})"
                )
        locked = [full.getJointId(name) for name in movable if name not in self.joint_names]
        model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full.copy()
        self._check_serial_revolute(model, urdf_path)

        self.nominal_model = model
        self.damping = np.array(model.damping, dtype=float).copy()
        if self.damping.shape != (n,):
            raise ModelError(f"{urdf_path}: damping vector has shape {self.damping.shape}, expected ({n},)")
        if np.any(self.damping < 0.0):
            raise ModelError(f"{urdf_path}: negative joint damping {self.damping.tolist()}")

        self.ee_frame = self._find_ee_frame(model)
        self.payload_mass = float(payload_mass)
        if self.payload_mass < 0.0:
            raise ModelError(f"payload_mass = {payload_mass!r} must be >= 0")
        true = model.copy()
        if self.payload_mass > 0.0:
            frame = true.frames[true.getFrameId(self.ee_frame)]
            point = pin.Inertia(self.payload_mass, np.array(frame.placement.translation), np.zeros((3, 3)))
            # The payload sits at the frame's placement in its parent joint frame (the last joint).
            true.inertias[frame.parentJoint] = true.inertias[frame.parentJoint] + point
        self.model = true
        self.data = true.createData()
        self.nominal_data = model.createData()

    # ------------------------------------------------------------------ construction helpers
    def _check_serial_revolute(self, model, urdf_path):
        for i in range(1, model.njoints):
            joint = model.joints[i]
            if _joint_axis(joint) is None:
                kind = joint.shortname()
                hint = " (a 'continuous' joint has nq = 2; use type 'revolute')" if "RUB" in kind else ""
                raise ModelError(
                    f"{urdf_path}: arm joint {model.names[i]!r} is {kind}; only revolute joints are supported{hint}"
                )
        for i in range(1, model.njoints):
            if model.parents[i] != i - 1:
                parent = model.names[model.parents[i]]
                expected = model.names[i - 1]
                raise ModelError(
                    f"{urdf_path}: arm joints do not form a serial chain: the parent of "
                    f"{model.names[i]!r} is {parent!r}, expected {expected!r}"
                )
        names = list(model.names)[1:]
        if model.nq != self.n or model.nv != self.n or names != list(self.joint_names):
            raise ModelError(
                f"{urdf_path}: the arm joints must be listed base to tip: got {list(self.joint_names)}, "
                f"the chain is {names}"
            )

    def _find_ee_frame(self, model) -> str:
        """The frame named "ee" if present, else the body/fixed frame attached to the last joint
        furthest from its origin (the tip link, if the URDF has a fixed tip link; else the last body)."""
        if model.existFrame("ee"):
            frame = model.frames[model.getFrameId("ee")]
            if frame.parentJoint != self.n:
                raise ModelError(
                    f"{self.urdf_path}: frame 'ee' is attached to joint "
                    f"{model.names[frame.parentJoint]!r}, not to the last arm joint {self.joint_names[-1]!r}"
                )
            return "ee"
        best, best_key = None, None
        for frame in model.frames:
            if frame.parentJoint == self.n and frame.type in (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT):
                # furthest from the joint origin; a body (link) frame before a fixed-joint frame
                key = (round(float(np.linalg.norm(frame.placement.translation)), 12), frame.type == pin.FrameType.BODY)
                if best_key is None or key > best_key:
                    best, best_key = frame.name, key
        if best is None:
            raise ModelError(f"{self.urdf_path}: no body attached to the last joint {self.joint_names[-1]!r}")
        return best

    def _md(self, nominal: bool):
        return (self.nominal_model, self.nominal_data) if nominal else (self.model, self.data)

    # ------------------------------------------------------------------ parameters and regressor
    def phi_r(self, nominal: bool = False) -> np.ndarray:
        """phi_r (11 n,) = [10 dynamic parameters per body (Inertia.toDynamicParameters), diag F_d]."""
        model = self.nominal_model if nominal else self.model
        pis = [np.asarray(model.inertias[j].toDynamicParameters()) for j in range(1, self.n + 1)]
        return np.concatenate(pis + [self.damping])

    def regressor(self, q, v, a) -> np.ndarray:
        """Y(q, qd, qdd) (n, 11 n) with Y phi_r = M qdd + C qd + G + F_d qd (shared by true and nominal arm)."""
        q, v, a = (np.asarray(x, dtype=float) for x in (q, v, a))
        Y = pin.computeJointTorqueRegressor(self.nominal_model, self.nominal_data, q, v, a)
        return np.hstack([np.reshape(Y, (self.n, 10 * self.n)), np.diag(v)])

    def regressor_many(self, Q, V, A) -> np.ndarray:
        """Regressors at N states: Q, V, A of shape (N, n) -> (N, n, 11 n)."""
        Q, V, A = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (Q, V, A))
        out = np.zeros((Q.shape[0], self.n, 11 * self.n))
        for k in range(Q.shape[0]):
            Y = pin.computeJointTorqueRegressor(self.nominal_model, self.nominal_data, Q[k], V[k], A[k])
            out[k, :, : 10 * self.n] = np.reshape(Y, (self.n, 10 * self.n))
            out[k, :, 10 * self.n :] = np.diag(V[k])
        return out

    # ------------------------------------------------------------------ dynamics (reference)
    def mass_matrix(self, q, nominal: bool = False) -> np.ndarray:
        """M(q) (n, n), symmetric."""
        model, data = self._md(nominal)
        M = np.reshape(pin.crba(model, data, np.asarray(q, dtype=float)), (self.n, self.n))
        return np.triu(M) + np.triu(M, 1).T

    def rnea(self, q, v, a, nominal: bool = False) -> np.ndarray:
        """Inverse dynamics M a + C v + G + F_d v (n,) [N m]."""
        model, data = self._md(nominal)
        v = np.asarray(v, dtype=float)
        tau = pin.rnea(model, data, np.asarray(q, dtype=float), v, np.asarray(a, dtype=float))
        return np.array(tau) + self.damping * v

    def aba(self, q, v, tau, nominal: bool = False) -> np.ndarray:
        """Forward dynamics qdd = M^-1 (tau - C v - G - F_d v) (n,) [rad/s^2]."""
        model, data = self._md(nominal)
        v = np.asarray(v, dtype=float)
        tau = np.asarray(tau, dtype=float) - self.damping * v
        return np.array(pin.aba(model, data, np.asarray(q, dtype=float), v, tau))

    def coriolis_matrix(self, q, v, nominal: bool = False) -> np.ndarray:
        """Pinocchio's C(q, v) (n, n): C v = Coriolis/centrifugal torques, Mdot - 2 C skew."""
        model, data = self._md(nominal)
        C = pin.computeCoriolisMatrix(model, data, np.asarray(q, dtype=float), np.asarray(v, dtype=float))
        return np.reshape(C, (self.n, self.n)).copy()

    def gravity_torque(self, q, nominal: bool = False) -> np.ndarray:
        """G(q) (n,) [N m]."""
        model, data = self._md(nominal)
        return np.array(pin.computeGeneralizedGravity(model, data, np.asarray(q, dtype=float)))

    def kinetic_energy(self, q, v, nominal: bool = False) -> float:
        """1/2 v^T M(q) v [J]."""
        model, data = self._md(nominal)
        return float(pin.computeKineticEnergy(model, data, np.asarray(q, dtype=float), np.asarray(v, dtype=float)))

    def potential_energy(self, q, nominal: bool = False) -> float:
        """Gravitational potential energy -sum_j m_j g . c_j(q) [J] (zero at the world origin)."""
        model, data = self._md(nominal)
        return float(pin.computePotentialEnergy(model, data, np.asarray(q, dtype=float)))

    def frame_placements(self, q) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World placement of every frame (bodies, joints, fixed frames) of the (reduced) model:
        name -> (R (3, 3), p (3,)). Locked rotor bodies are at their q = 0 placement."""
        model, data = self.model, self.data
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        out = {}
        for fid, frame in enumerate(model.frames):
            oMf = data.oMf[fid]
            out[frame.name] = (np.array(oMf.rotation), np.array(oMf.translation))
        return out

    # ------------------------------------------------------------------ numba export
    def chain(self, nominal: bool = False) -> ChainArrays:
        """Flat arrays of the serial chain for :func:`tendonlab.plant.link_accel` (fresh scratch arrays)."""
        model = self.nominal_model if nominal else self.model
        n = self.n
        rot = np.zeros((n, 3, 3))
        trans = np.zeros((n, 3))
        axis = np.zeros((n, 3))
        mass = np.zeros(n)
        com = np.zeros((n, 3))
        inertia = np.zeros((n, 3, 3))
        for i in range(n):
            j = i + 1
            placement = model.jointPlacements[j]
            rot[i] = placement.rotation
            trans[i] = placement.translation
            axis[i] = _joint_axis(model.joints[j])
            body = model.inertias[j]
            mass[i] = body.mass
            com[i] = body.lever
            inertia[i] = body.inertia
        gravity = np.array(model.gravity.linear, dtype=float)
        return ChainArrays(
            rot=np.ascontiguousarray(rot),
            trans=np.ascontiguousarray(trans),
            axis=np.ascontiguousarray(axis),
            mass=mass,
            com=np.ascontiguousarray(com),
            inertia=np.ascontiguousarray(inertia),
            gravity=gravity,
            damping=self.damping.copy(),
            work_vec=np.zeros((n, N_WORK_VEC, 3)),
            work_mat=np.zeros((n, n + 2)),
        )
