"""The platform's MJCF: write a platform's parameters into it, compile it, check it.

The shipped file (platform_1dof.xml) holds the geometry of the shipped platform.  A user with a
different platform YAML gets the file with *their* parameters written in at build time
(``write_params=True``, the default): the YAML is the one source of the platform for the whole
stack (driver, controller, monitor), and a MuJoCo twin that refused every other platform would
be no cross-check of it.  Writing is safe because the compiled model is then checked against
the parameters anyway (a file whose structure the writer does not know, e.g. an extra massive
body or a moved joint, is refused).  ``write_params=False`` is the strict mode for a
hand-made MJCF: any disagreement is refused with MjcfMismatchError (file, parameter, both
values).  The engine's numerics (timestep, integrator, constraint time constants) are written
in both modes: they are choices of this engine, not properties of the platform.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import ModelParameterError
from ..model.leg import Leg
from ..model.params import PlantParams
from ._mujoco import import_mujoco
from .errors import MjcfMismatchError, UnsupportedPlatformError

SHIPPED_MJCF = Path(__file__).with_name("platform_1dof.xml")
INTEGRATORS = ("RK4", "Euler", "implicitfast")
TINY_INERTIA = 1e-9  # about a link's own axis: never excited (planar motion), must be > 0
RTOL = 1e-9  # the compiled doubles against the parameters (MuJoCo parses the written repr)
HINGE_AXIS = (0.0, 1.0, 0.0)
# Names the builder and the plant rely on.
BODIES = ("shank", "thigh", "torso")
JOINTS = ("rail", "ankle", "knee")
EQUALITY = "hip_over_ankle"
FOOT_HELD = "foot_held"
POINT_MASS_INERTIA = 1e-6  # kg m^2: the torso's own inertia must stay negligible


@dataclass(frozen=True)
class PlatformGeometry:
    """What the MJCF must hold: the leg's and the plant's parameters (SI)."""

    l1: float
    l2: float
    a1: float
    a2: float
    m1: float
    m2: float
    m3: float
    i1: float
    i2: float
    q2_min: float
    q2_max: float
    g: float

    @classmethod
    def of(cls, leg: Leg, params: PlantParams) -> PlatformGeometry:
        require_supported(leg, params)
        return cls(leg.l1, leg.l2, leg.a1, leg.a2, leg.m1, leg.m2, leg.m3, leg.i1, leg.i2,
                   float(params.q2_min), float(params.q2_max), float(params.g))

    @property
    def total_mass(self) -> float:
        return self.m1 + self.m2 + self.m3


def require_supported(leg: Leg, params: PlantParams) -> None:
    """Refuse what this model cannot represent exactly (UnsupportedPlatformError)."""
    if not math.isclose(leg.l1, leg.l2, rel_tol=1e-12):
        raise UnsupportedPlatformError(
            "leg.l2", leg.l2, f"= l1 = {leg.l1:g} m: the MuJoCo model keeps the hip over the "
            "ankle with the linear joint equality ankle = -q2/2, exact only for l1 = l2")
    if params.ground_restitution != 0.0:
        raise UnsupportedPlatformError(
            "plant.ground_restitution", params.ground_restitution,
            "0 in the MuJoCo model (its contact is critically damped: a plastic touchdown)")


# --------------------------------------------------------------------------- reading the file
def read_mjcf(path: Path | str) -> ET.ElementTree:
    """Parse an MJCF file; a missing or malformed one is a ModelParameterError naming it."""
    p = Path(path)
    try:
        return ET.parse(p)
    except FileNotFoundError:
        raise ModelParameterError("mjcf", str(p), "an existing MJCF file") from None
    except (ET.ParseError, OSError) as exc:
        raise ModelParameterError("mjcf", str(p), f"a readable MJCF (XML) file: {exc}") from None


def _named(root: ET.Element, tag: str, name: str, path: Path | str) -> ET.Element:
    el = root.find(f".//{tag}[@name='{name}']")
    if el is None:
        raise MjcfMismatchError(path, f"<{tag} name='{name}'>", "missing", "present")
    return el


def _child(parent: ET.Element, tag: str, path: Path | str) -> ET.Element:
    el = parent.find(tag)
    if el is None:
        raise MjcfMismatchError(path, f"<{tag}> of <{parent.tag} name='{parent.get('name')}'>",
                                "missing", "present")
    return el


def _vec(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


# --------------------------------------------------------------------------- writing
def write_platform(root: ET.Element, geo: PlatformGeometry, path: Path | str) -> None:
    """Write the platform's masses, lengths, CoM offsets, inertias, stops and gravity."""
    for body, length, com, mass, inertia in (
            ("shank", geo.l1, geo.a1, geo.m1, geo.i1), ("thigh", geo.l2, geo.a2, geo.m2, geo.i2)):
        inertial = _child(_named(root, "body", body, path), "inertial", path)
        inertial.set("pos", _vec(0.0, 0.0, com))  # a1 from the ankle, a2 from the knee
        inertial.set("mass", repr(mass))
        inertial.set("diaginertia", _vec(inertia, inertia, TINY_INERTIA))
        _named(root, "geom", body, path).set("fromto", _vec(0, 0, 0, 0, 0, length))
    _named(root, "body", "thigh", path).set("pos", _vec(0.0, 0.0, geo.l1))
    torso = _named(root, "body", "torso", path)
    torso.set("pos", _vec(0.0, 0.0, geo.l2))
    _child(torso, "inertial", path).set("mass", repr(geo.m3))
    radius = float(_named(root, "geom", "foot", path).get("size", "0.01").split()[0])
    _named(root, "geom", "floor", path).set("pos", _vec(0.0, 0.0, -radius))
    _named(root, "joint", "knee", path).set("range", _vec(geo.q2_min, geo.q2_max))
    _option(root).set("gravity", _vec(0.0, 0.0, -geo.g))


def _option(root: ET.Element) -> ET.Element:
    el = root.find("option")
    if el is None:
        el = ET.SubElement(root, "option")
    return el


def write_numerics(root: ET.Element, timestep: float, integrator: str,
                   path: Path | str) -> None:
    """The engine's own choices: timestep, integrator, and the contact and equality time
    constant 2 x timestep (the stiffest MuJoCo's refsafe rule allows)."""
    if integrator not in INTEGRATORS:
        raise ModelParameterError("integrator", integrator, "one of " + ", ".join(INTEGRATORS))
    if not (math.isfinite(timestep) and 0.0 < timestep <= 1e-3):
        raise ModelParameterError("timestep", timestep, "in (0, 0.001] s")
    opt = _option(root)
    opt.set("timestep", repr(float(timestep)))
    opt.set("integrator", integrator)
    ref = _vec(2.0 * timestep, 1.0)
    for tag, name in (("geom", "floor"), ("geom", "foot"), ("joint", EQUALITY)):
        holder = root.find("equality") if name == EQUALITY else root
        el = holder.find(f".//{tag}[@name='{name}']") if holder is not None else None
        if el is None:
            raise MjcfMismatchError(path, f"<{tag} name='{name}'>", "missing", "present")
        el.set("solref", ref)


# --------------------------------------------------------------------------- compiling
def compile_mjcf(text: str, path: Path | str) -> Any:
    """Compile MJCF text (mujoco.MjModel); a compiler error names the file."""
    mujoco = import_mujoco()
    try:
        return mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        raise ModelParameterError("mjcf", str(path), f"an MJCF MuJoCo compiles: {exc}") from None


def hold_foot_down(root: ET.Element, path: Path | str) -> None:
    """The foot held on the ground, which may then pull (the ablation's take-off forced at
    the straight leg): the rail fixed at 0 by a joint equality, the ground contact off."""
    floor = _named(root, "geom", "floor", path)
    floor.set("contype", "0")
    floor.set("conaffinity", "0")
    equality = root.find("equality")
    if equality is None:
        equality = ET.SubElement(root, "equality")
    held = _named(root, "joint", EQUALITY, path)
    ET.SubElement(equality, "joint", name=FOOT_HELD, joint1="rail", polycoef="0 0 0 0 0",
                  solref=held.get("solref", "0.0004 1"),
                  solimp=held.get("solimp", "0.9999 0.9999 0.001 0.5 2"))


def build_model(leg: Leg, params: PlantParams, *, timestep: float, integrator: str = "RK4",
                mjcf: Path | str | None = None, write_params: bool = True,
                hold_foot: bool = False) -> Any:
    """The compiled model of the platform (parameters written in unless write_params is
    False), checked against the parameters (MjcfMismatchError on any disagreement).
    hold_foot: the foot held on the ground (hold_foot_down), for the ablation."""
    path = Path(mjcf) if mjcf is not None else SHIPPED_MJCF
    geo = PlatformGeometry.of(leg, params)
    tree = read_mjcf(path)
    root = tree.getroot()
    if write_params:
        write_platform(root, geo, path)
    write_numerics(root, timestep, integrator, path)
    if hold_foot:
        hold_foot_down(root, path)
    model = compile_mjcf(ET.tostring(root, encoding="unicode"), path)
    check_model(model, geo, path, hold_foot=hold_foot)
    return model


# --------------------------------------------------------------------------- checking
def _id(model: Any, kind: str, name: str, path: Path | str) -> int:
    mujoco = import_mujoco()
    obj = {"body": mujoco.mjtObj.mjOBJ_BODY, "joint": mujoco.mjtObj.mjOBJ_JOINT,
           "site": mujoco.mjtObj.mjOBJ_SITE, "geom": mujoco.mjtObj.mjOBJ_GEOM}[kind]
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise MjcfMismatchError(path, f"{kind} '{name}'", "missing", "present")
    return int(i)


def _same(path: Path | str, parameter: str, mjcf_value: Any, model_value: Any) -> None:
    a = np.atleast_1d(np.asarray(mjcf_value, dtype=float))
    b = np.atleast_1d(np.asarray(model_value, dtype=float))
    if a.shape != b.shape or not np.allclose(a, b, rtol=RTOL, atol=1e-12):
        def show(x: np.ndarray) -> object:
            return float(x[0]) if x.size == 1 else [float(v) for v in x]
        raise MjcfMismatchError(path, parameter, show(a), show(b))


def inertia_about(model: Any, body: int, axis: tuple[float, float, float]) -> float:
    """A body's rotational inertia about its CoM along `axis` (body frame): the principal
    inertia turned by body_iquat (the compiler may reorder or rotate principal axes)."""
    mujoco = import_mujoco()
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    a = rot.reshape(3, 3).T @ np.asarray(axis, dtype=float)  # the axis in the inertial frame
    return float(np.dot(model.body_inertia[body], a * a))


def check_model(model: Any, geo: PlatformGeometry, path: Path | str, *,
                hold_foot: bool = False) -> None:
    """Compare the compiled model with the parameters: masses, CoM positions, inertias, link
    lengths (body and geom positions, capsule sizes), knee range, the joint structure, the
    hip-over-ankle equality and gravity.  MjcfMismatchError on the first difference."""
    mujoco = import_mujoco()
    b = {n: _id(model, "body", n, path) for n in BODIES}
    j = {n: _id(model, "joint", n, path) for n in JOINTS}
    _same(path, "number of joints (rail, ankle, knee)", model.njnt, 3)
    for name, kind, axis, body in (
            ("rail", mujoco.mjtJoint.mjJNT_SLIDE, (0.0, 0.0, 1.0), "shank"),
            ("ankle", mujoco.mjtJoint.mjJNT_HINGE, HINGE_AXIS, "shank"),
            ("knee", mujoco.mjtJoint.mjJNT_HINGE, HINGE_AXIS, "thigh")):
        _same(path, f"joint '{name}' type", int(model.jnt_type[j[name]]), int(kind))
        _same(path, f"joint '{name}' axis", model.jnt_axis[j[name]], axis)
        _same(path, f"joint '{name}' body", int(model.jnt_bodyid[j[name]]), b[body])
        _same(path, f"joint '{name}' position in its body", model.jnt_pos[j[name]], (0, 0, 0))
    _same(path, "shank mass (m1)", model.body_mass[b["shank"]], geo.m1)
    _same(path, "thigh mass (m2)", model.body_mass[b["thigh"]], geo.m2)
    _same(path, "torso mass (m3)", model.body_mass[b["torso"]], geo.m3)
    _same(path, "total mass (M = m1 + m2 + m3)", float(np.sum(model.body_mass)),
          geo.total_mass)
    _same(path, "ankle position (shank body at the world origin)", model.body_pos[b["shank"]],
          (0, 0, 0))
    _same(path, "shank length (l1): knee (thigh body) position", model.body_pos[b["thigh"]],
          (0, 0, geo.l1))
    _same(path, "thigh length (l2): hip (torso body) position", model.body_pos[b["torso"]],
          (0, 0, geo.l2))
    _same(path, "shank CoM (a1 above the ankle)", model.body_ipos[b["shank"]], (0, 0, geo.a1))
    _same(path, "thigh CoM (a2 above the knee)", model.body_ipos[b["thigh"]], (0, 0, geo.a2))
    _same(path, "torso CoM (the load at the hip)", model.body_ipos[b["torso"]], (0, 0, 0))
    _same(path, "shank inertia about its CoM (i1)",
          inertia_about(model, b["shank"], HINGE_AXIS), geo.i1)
    _same(path, "thigh inertia about its CoM (i2)",
          inertia_about(model, b["thigh"], HINGE_AXIS), geo.i2)
    torso_inertia = inertia_about(model, b["torso"], HINGE_AXIS)
    if torso_inertia > POINT_MASS_INERTIA:
        raise MjcfMismatchError(path, "torso inertia about the hip axis (a point load)",
                                torso_inertia, f"<= {POINT_MASS_INERTIA:g} kg m^2")
    foot, floor = _id(model, "geom", "foot", path), _id(model, "geom", "floor", path)
    radius = float(model.geom_size[foot][0])
    _same(path, "foot geom type (sphere)", int(model.geom_type[foot]),
          int(mujoco.mjtGeom.mjGEOM_SPHERE))
    _same(path, "foot geom body (shank)", int(model.geom_bodyid[foot]), b["shank"])
    _same(path, "foot position (centred on the ankle)", model.geom_pos[foot], (0, 0, 0))
    _same(path, "ground height (-foot radius: ankle at z = 0 on contact)",
          model.geom_pos[floor][2], -radius)
    for body, length in (("shank", geo.l1), ("thigh", geo.l2)):
        g = _id(model, "geom", body, path)
        _same(path, f"{body} capsule half-length", model.geom_size[g][1], length / 2)
        _same(path, f"{body} capsule centre", model.geom_pos[g], (0, 0, length / 2))
    _same(path, "knee range (q2_min, q2_max)", model.jnt_range[j["knee"]],
          (geo.q2_min, geo.q2_max))
    _same(path, "knee range limited (hard stops)", int(model.jnt_limited[j["knee"]]), 1)
    _same(path, "gravity", model.opt.gravity, (0, 0, -geo.g))
    _check_equality(model, j, path, 2 if hold_foot else 1)


def _check_equality(model: Any, j: dict[str, int], path: Path | str, count: int) -> None:
    mujoco = import_mujoco()
    _same(path, "number of equality constraints", model.neq, count)
    e = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, EQUALITY)
    if e < 0:
        raise MjcfMismatchError(path, f"equality '{EQUALITY}'", "missing", "present")
    _same(path, "equality type (joint)", int(model.eq_type[e]), int(mujoco.mjtEq.mjEQ_JOINT))
    _same(path, "equality joint1 (ankle)", int(model.eq_obj1id[e]), j["ankle"])
    _same(path, "equality joint2 (knee)", int(model.eq_obj2id[e]), j["knee"])
    _same(path, "equality polycoef (ankle = -q2/2)", model.eq_data[e][:5], (0, -0.5, 0, 0, 0))
