"""MujocoPlant: the 1-DOF platform in MuJoCo, with PlatformPlant's interface.

An independent engine for the same platform (evrr_model.md §4): MuJoCo integrates the
multibody (shank, thigh and the torso load as rigid bodies on a vertical slide, the hip held
over the ankle by a joint equality, the foot in unilateral contact with the ground, the knee's
hard stops as MuJoCo's limit constraint; platform_1dof.xml says why the slide carries the
ankle).  What MuJoCo has no element for comes from the same model objects the project's plant
uses (leg, transmission, motor, plant parameters):

- the knee drive: joint torque k(q2) tau_m eta when the motor drives the joint
  (tau_m q2_dot >= 0), k(q2) tau_m / eta when it is back-driven, as a generalized force;
- the rotor: its kinetic energy 1/2 J_rotor (k q2_dot)^2 is that of an inertia J_rotor k^2 on
  the knee coordinate whose value depends on q2.  Lagrange: d/dt(J_r k^2 q2_dot) - d/dq2
  (1/2 J_r k^2 q2_dot^2) = J_r k^2 q2_dd + 2 J_r k k' q2_dot^2 - J_r k k' q2_dot^2, i.e. the
  inertia J_r k^2 (the knee dof's armature, rewritten every substep) plus the velocity-product
  term J_r k k' q2_dot^2, which MuJoCo's constant-armature equations lack and which is
  applied as the generalized force -J_r k k' q2_dot^2;
- the rail friction, the plant's formula: F = -(c_v v + c_c v / (|v| + v_eps)) on the hip's
  vertical speed v, a vertical force on the torso body (at the hip).

The drive, rotor-velocity and friction forces are computed inside MuJoCo's forward pass (its
control callback, mjcb_control, set only while this plant resets or steps: the callback is
process-wide, so one thread at a time), from the kinematics of the state being evaluated:
with RK4, at each of its four stages.  The armature is set before each substep (MuJoCo
builds the mass matrix before the callback) and held over it.

Integrator and step: MuJoCo's RK4, 5 substeps per 1 ms period (0.2 ms; the contact and the
equality then have MuJoCo's stiffest time constant 2 x 0.2 ms).  Measured against the plant
on the shipped burst: take-off time, angle, CoM velocity and H agree to ~1e-7 (relative) at 5
substeps and still to ~2e-6 at 2; RK4 costs about three Euler steps.  MuJoCo's default
semi-implicit Euler is first order here (the mass matrix depends on q2): at 0.1 ms it lost
0.3 % of the drive's work by take-off and gave a CoM velocity 0.25 % low, halving with each
halved step.  The armature held over a substep is likewise first order unless taken at the
predicted mid-substep angle (_prepare): held at the substep's start it cost 6e-5 of the CoM
velocity.

Ground force: the normal force of the foot's contact (mj_contactForce), evaluated at the
reported state (one mj_forward after the period's last substep).  in_contact: that force is
positive.  hold_foot=True (the ablation's forced stance) holds the foot on the ground by a
joint equality on the rail instead: the ground force is then that constraint's, and may
pull.  Heights are above the ground: the ground plane sits a foot radius below z = 0, so
the ankle is at z = 0 when the foot touches.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import ModelParameterError
from ..model.leg import Leg
from ..model.mechanism import Transmission, make_transmission, ratio_function
from ..model.motor import MotorModel
from ..model.params import PLATFORM_1DOF, PlantParams, _positive, check_knee_angle
from ..model.plant import FLIGHT, STANCE, PlantState
from ._mujoco import import_mujoco
from .mjcf import build_model

DEFAULT_SUBSTEPS = 5
DEFAULT_INTEGRATOR = "RK4"
# MuJoCo makes a contact row only for dist < margin (0): a foot placed exactly on the ground
# would start in free fall.  Placed this far into it, it starts in contact (far below any
# reported precision; the stance penetration under load is ~1e-10 m).
SEAT_DEPTH = 1e-9


class MujocoPlant:
    """The simulated platform in MuJoCo: step(motor_torque) advances exactly dt."""

    def __init__(self, leg: Leg, transmission: Transmission, motor: MotorModel,
                 params: PlantParams, dt: float = 1e-3, q2_0: float = -2.27, *,
                 substeps: int = DEFAULT_SUBSTEPS, integrator: str = DEFAULT_INTEGRATOR,
                 mjcf: Path | str | None = None, write_params: bool = True,
                 hold_foot: bool = False) -> None:
        self._mj = import_mujoco()
        self.leg = leg
        self.transmission = transmission
        self.motor = motor
        self.params = params
        self.dt = _positive("dt", dt)
        if self.dt > 0.1:
            raise ModelParameterError("dt", dt, "in (0, 0.1] s")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ModelParameterError("substeps", substeps, "an integer >= 1")
        self.substeps = substeps
        self._h = self.dt / substeps
        self.integrator = integrator
        self.hold_foot = hold_foot  # the foot held on the ground (ablation: forced stance)
        self.model = build_model(leg, params, timestep=self.dt / substeps,
                                 integrator=integrator, mjcf=mjcf, write_params=write_params,
                                 hold_foot=hold_foot)
        self.data = self._mj.MjData(self.model)
        self._probe = self._mj.MjData(self.model)  # for queries that must not touch the state
        self._bind()
        self._ratio = ratio_function(transmission)
        self._Jr = float(motor.rotor_inertia)
        self._eta = float(params.screw_efficiency)
        self._inv_eta = 1.0 / self._eta
        self._cv = float(params.track_viscous)
        self._cc = float(params.track_coulomb)
        self._v_eps = float(params.coulomb_velocity_scale)
        self._q_min, self._q_max = float(params.q2_min), float(params.q2_max)
        self.total_mass = float(np.sum(self.model.body_mass))
        self._g = float(params.g)
        self._stop_refs = self._stop_solrefs()
        self._stop_end = -1
        self._tau_m = self._tau_j = 0.0
        self.reset(q2_0)

    @classmethod
    def platform(cls, dt: float = 1e-3, q2_0: float = -2.27,
                 params: PlantParams | None = None, **options: Any) -> MujocoPlant:
        """The experiment's platform (§7) with the default motor."""
        return cls(Leg(PLATFORM_1DOF["leg"]()), make_transmission(PLATFORM_1DOF["mechanism"]()),
                   MotorModel(PLATFORM_1DOF["motor"]()),
                   params if params is not None else PLATFORM_1DOF["plant"](), dt, q2_0,
                   **options)

    @classmethod
    def from_platform(cls, platform: Any, dt: float = 1e-3, q2_0: float = -2.27,
                      **options: Any) -> MujocoPlant:
        """From an evrr_control.platform_params.Platform (a platform YAML)."""
        return cls(platform.leg, platform.transmission, platform.motor, platform.plant_params,
                   dt, q2_0, **options)

    # -- set-up -----------------------------------------------------------------------------
    def _bind(self) -> None:
        mj, m = self._mj, self.model
        jid = {n: mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, n) for n in ("rail", "ankle", "knee")}
        self._jknee = jid["knee"]
        self._qa = {n: int(m.jnt_qposadr[i]) for n, i in jid.items()}
        self._va = {n: int(m.jnt_dofadr[i]) for n, i in jid.items()}
        self._rail_v, self._knee_v = self._va["rail"], self._va["knee"]
        self._knee_q = self._qa["knee"]
        self._torso = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "torso")
        self._foot = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "foot")
        self._jac = np.zeros((3, m.nv))
        self._jac_z = self._jac[2]
        self._jac_body = mj.mj_jacBody
        self._f6 = np.zeros(6)
        self._mv = np.zeros(m.nv)
        d = self.data  # views onto MuJoCo's buffers, valid as long as the data lives
        self._qpos, self._qvel = d.qpos, d.qvel
        self._qfrc, self._xfrc = d.qfrc_applied, d.xfrc_applied

    def _place(self, q2: float, q2_dot: float, foot_height: float, foot_velocity: float,
               data: Any = None) -> None:
        """qpos/qvel for the knee state with the ankle at (foot_height, foot_velocity):
        ankle = -q2/2 (the equality), the rail is the ankle's height."""
        d = self.data if data is None else data
        d.qpos[self._qa["rail"]] = foot_height
        d.qpos[self._qa["ankle"]] = -0.5 * q2
        d.qpos[self._qa["knee"]] = q2
        d.qvel[self._va["rail"]] = foot_velocity
        d.qvel[self._va["ankle"]] = -0.5 * q2_dot
        d.qvel[self._va["knee"]] = q2_dot

    def stance_knee_inertia(self, q2: float) -> float:
        """MuJoCo's inertia along the stance motion (ankle fixed) per unit q2_dot at q2,
        rotor included: t' M t with t = (0, -1/2, 1) the stance tangent (rail, ankle, knee)."""
        mj, m, d = self._mj, self.model, self._probe
        self._place(q2, 1.0, 0.0, 0.0, d)
        k, _ = self._ratio(q2)
        kv = self._knee_v
        armature = float(m.dof_armature[kv])
        m.dof_armature[kv] = self._Jr * k * k
        mj.mj_fwdPosition(m, d)
        m.dof_armature[kv] = armature  # the running state's own, until its next substep
        mj.mj_mulM(m, d, self._mv, d.qvel)
        return float(d.qvel @ self._mv)

    @property
    def com_height_straight(self) -> float:
        """y_CoM,s from MuJoCo's own kinematics: the CoM height with the leg straight and the
        ankle on the ground."""
        mj, m, d = self._mj, self.model, self._probe
        self._place(0.0, 0.0, 0.0, 0.0, d)
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        return float(d.subtree_com[0][2])

    def _stop_solrefs(self) -> tuple[np.ndarray, np.ndarray]:
        """solreflimit for the flexion and the extension stop, MuJoCo's direct form
        (-stiffness, -damping) in knee acceleration units: the plant's stop stiffness and
        damping per unit stance knee inertia at that stop, so that a knee pressed into a stop
        by its own momentum decelerates as in the plant (one solref per end: the inertia
        differs some 50-fold between the crouch and the straight leg).  Unlike the plant's
        penalty torque, MuJoCo's limit is a constraint: a torque pressing into the stop is
        resisted in full."""
        refs = []
        for q in (self._q_min, self._q_max):
            m_eff = self.stance_knee_inertia(q)
            refs.append(np.array([-self.params.hard_stop_stiffness / m_eff,
                                  -self.params.hard_stop_damping / m_eff]))
        return refs[0], refs[1]

    def _select_stop(self, q: float) -> None:
        end = 0 if q < 0.5 * (self._q_min + self._q_max) else 1
        if end != self._stop_end:
            self.model.jnt_solref[self._jknee] = self._stop_refs[end]
            self._stop_end = end

    # -- dynamics ---------------------------------------------------------------------------
    def _prepare(self, lead: float = 0.5) -> None:
        """Before a substep: the rotor's armature J_r k(q2)^2 (MuJoCo puts it into the mass
        matrix before any callback, so it is held over the substep) at the knee angle
        predicted `lead` substeps ahead (mid-substep: the hold is then of second order, where
        the substep's start leaves a first-order error, 6e-5 of the take-off velocity), and
        the nearer stop's solreflimit."""
        d = self.data
        q = float(d.qpos[self._knee_q])
        k, _ = self._ratio(q + lead * self._h * float(d.qvel[self._knee_v]))
        self.model.dof_armature[self._knee_v] = self._Jr * k * k
        self._select_stop(q)

    def _control(self, m: Any, d: Any) -> None:
        """mjcb_control, inside MuJoCo's forward pass (kinematics of the evaluated state
        current; with RK4 once per stage): the drive's and the rotor's generalized force on
        the knee and the rail friction at the hip, from the held motor torque.  Reads and
        writes this plant's cached array views (the callback runs 4 x substeps per period)."""
        kv = self._knee_v
        q = self._qpos[self._knee_q].item()
        qd = self._qvel[kv].item()
        tau_m = self._tau_m
        k, kp = self._ratio(q)
        tau_j = k * tau_m * (self._eta if tau_m * qd >= 0.0 else self._inv_eta)
        self._qfrc[kv] = tau_j - self._Jr * k * kp * qd * qd
        self._jac_body(m, d, self._jac, None, self._torso)
        vh = (self._jac_z @ self._qvel).item()  # the hip's vertical speed
        self._xfrc[self._torso, 2] = -(self._cv * vh + self._cc * vh / (abs(vh) + self._v_eps))
        self._tau_j = tau_j

    @contextmanager
    def _forces(self, tau_m: float) -> Iterator[None]:
        """This plant's forces in MuJoCo's (process-wide) control callback, for one call."""
        mj = self._mj
        self._tau_m = tau_m
        previous = mj.get_mjcb_control()
        mj.set_mjcb_control(self._control)
        try:
            yield
        finally:
            mj.set_mjcb_control(previous)

    def _evaluate(self) -> None:
        """mj_forward at the current state (inside _forces): the report's ground force."""
        self._prepare(0.0)  # this very state's inertia
        self._mj.mj_forward(self.model, self.data)

    # -- public API -------------------------------------------------------------------------
    def reset(self, q2: float, q2_dot: float = 0.0, foot_height: float = 0.0,
              foot_velocity: float = 0.0, t: float = 0.0) -> PlantState:
        """Place the leg at (q2, q2_dot); foot on the ground unless foot_height > 0."""
        q2 = check_knee_angle("q2", q2)
        if not math.isfinite(q2_dot):
            raise ModelParameterError("q2_dot", q2_dot, "a finite number (rad/s)")
        if not (math.isfinite(foot_height) and foot_height >= 0.0):
            raise ModelParameterError("foot_height", foot_height, ">= 0 m")
        if not math.isfinite(foot_velocity):
            raise ModelParameterError("foot_velocity", foot_velocity, "a finite number (m/s)")
        mj = self._mj
        mj.mj_resetData(self.model, self.data)
        if foot_height > 0.0:
            self._place(q2, float(q2_dot), float(foot_height), float(foot_velocity))
        else:
            self._place(q2, float(q2_dot), -SEAT_DEPTH, 0.0)
        self._t = float(t)
        self.data.time = self._t
        with self._forces(0.0):
            self._evaluate()
        self._state = self._make_state(self._tau_j)
        return self._state

    def step(self, motor_torque: float) -> PlantState:
        """Hold motor_torque (N m at the motor shaft) for dt; return the new state."""
        tau_m = float(motor_torque)
        if not math.isfinite(tau_m):
            raise ModelParameterError("motor_torque", motor_torque, "a finite number (N m)")
        m, d = self.model, self.data
        prepare, step = self._prepare, self._mj.mj_step
        with self._forces(tau_m):
            for _ in range(self.substeps):
                prepare()
                step(m, d)
            self._evaluate()  # the ground force at the reported state
        self._t += self.dt
        self._state = self._make_state(self._tau_j)
        return self._state

    @property
    def state(self) -> PlantState:
        return self._state

    @property
    def knee_acceleration(self) -> float:
        """q2_dd at the reported state (MuJoCo's forward dynamics), rad/s^2."""
        return float(self.data.qacc[self._knee_v])

    def ground_force(self) -> float:
        """Sum of the normal forces of the foot's contacts, N (>= 0).  A held foot
        (hold_foot): the constraint force on the rail, which may pull (< 0)."""
        mj, m, d = self._mj, self.model, self.data
        if self.hold_foot:
            return float(d.qfrc_constraint[self._rail_v])
        total = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if self._foot in (c.geom1, c.geom2):
                mj.mj_contactForce(m, d, i, self._f6)
                total += float(self._f6[0])
        return total

    def _make_state(self, tau_j: float) -> PlantState:
        mj, m, d = self._mj, self.model, self.data
        q = float(d.qpos[self._knee_q])
        qd = float(d.qvel[self._knee_v])
        mj.mj_subtreeVel(m, d)
        f_g = self.ground_force()
        contact = f_g > 0.0 or self.hold_foot
        k, _ = self._ratio(q)
        return PlantState(
            self._t, q, qd, float(self.transmission.motor_angle(q)), k * qd,
            float(d.subtree_com[0][2]), float(d.subtree_linvel[0][2]),
            float(d.xpos[self._torso][2]), contact, f_g, STANCE if contact else FLIGHT,
            q < self._q_min or q > self._q_max, float(d.qpos[self._qa["rail"]]),
            float(d.qvel[self._rail_v]), tau_j)

    def energy(self) -> float:
        """Total mechanical energy (J): MuJoCo's kinetic energy 1/2 v' M v (links, torso and
        the rotor as the knee's armature) and gravity (ground at z = 0).  MuJoCo's limit
        constraint stores no potential energy: unlike the plant, no hard-stop term."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_mulM(m, d, self._mv, d.qvel)
        kinetic = 0.5 * float(d.qvel @ self._mv)
        potential = self._g * float(m.body_mass @ d.xipos[:, 2])
        return kinetic + potential

    @property
    def takeoff_energy(self) -> float:
        """W = 1/2 M y_CoM_d^2 + M g y_CoM of the current state (paper Eq. 13)."""
        s = self._state
        return 0.5 * self.total_mass * s.y_com_dot**2 + self.total_mass * self._g * s.y_com

    def __repr__(self) -> str:
        return (f"MujocoPlant(dt={self.dt}, substeps={self.substeps}, "
                f"integrator={self.integrator!r}, transmission={self.transmission!r})")
