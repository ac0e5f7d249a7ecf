"""MJCF edits that change a robot's morphology before compilation (walker foot, cheetah torso).

Each editor is ``fn(xml: str, factor: float) -> str`` and scales one length of the standard dm_control
model by ``factor`` (1.0 gives a model equal to the standard one). Because the edit happens in the MJCF,
MuJoCo derives everything else from the new geometry at compile time: the geom's mass and inertia
(density x volume), the body's centre of mass, and the contacts.

* ``foot_length`` (walker): the LEFT foot sole, geom ``left_foot``, a capsule along the foot body's x
  axis with half-length h0 = 0.1 (dm_control ``walker.xml``). New half-length h = factor * h0. The heel
  end (x = -h0 in the foot frame, 0.04 behind the ankle) stays where it is, so the sole grows or shrinks
  at the toes: the geom centre moves to x = -h0 + h.
* ``torso_length`` (cheetah): the torso capsule ``torso`` spans x in [-0.5, 0.5] (``cheetah.xml``). New
  span [-0.5 L, 0.5 L]; the thighs, attached at the torso's ends (``bthigh`` at x = -0.5, ``fthigh`` at
  x = +0.5), move with the ends, and the head (at x = 0.6, 0.1 in front of the torso's front end) keeps
  its offset from the front end. ``cheetah.xml`` normalises its total mass to 14 (``settotalmass``),
  which would hide the change of mass; the editor replaces that by the equivalent uniform density (the
  one that gives 14 at L = 1), so at L = 1 the masses equal the standard model's, and a longer torso is
  heavier.

Sizes in a compiled model: ``model.geom_size[g] = (radius, half-length, 0)`` for a capsule.
"""
from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from typing import Callable, Dict

WALKER_FOOT_HALF_LENGTH = 0.1      # dm_control walker.xml, geom left_foot size="0.05 0.1"
CHEETAH_TORSO_HALF_LENGTH = 0.5    # dm_control cheetah.xml, geom torso fromto="-.5 0 0 .5 0 0"
CHEETAH_HEAD_X = 0.6               # head geom pos=".6 0 .1"
CHEETAH_TOTAL_MASS = 14.0          # cheetah.xml <compiler settotalmass="14"/>


def _floats(text: str):
    return [float(x) for x in text.split()]


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _find(root: ET.Element, tag: str, name: str) -> ET.Element:
    for el in root.iter(tag):
        if el.get("name") == name:
            return el
    raise ValueError(f"the model has no <{tag} name={name!r}>; is this the dm_control model?")


def _check_factor(name: str, factor: float, low: float = 0.1, high: float = 5.0) -> float:
    factor = float(factor)
    if not low <= factor <= high:
        raise ValueError(f"{name} factor {factor} is outside [{low}, {high}] (a multiple of the "
                         f"standard length)")
    return factor


def walker_foot_length(xml, factor: float) -> str:
    """Scales the walker's left foot sole (geom ``left_foot``) by ``factor``, heel fixed."""
    factor = _check_factor("foot_length", factor)
    root = ET.fromstring(xml)
    geom = _find(root, "geom", "left_foot")
    radius, half = _floats(geom.get("size"))
    if abs(half - WALKER_FOOT_HALF_LENGTH) > 1e-9 or geom.get("pos") is not None:
        raise ValueError("left_foot is not the standard dm_control foot (size 0.05 0.1, no pos)")
    new_half = factor * half
    geom.set("size", _fmt([radius, new_half]))
    geom.set("pos", _fmt([-half + new_half, 0.0, 0.0]))   # along the foot body's x axis
    return ET.tostring(root, encoding="unicode")


@functools.lru_cache(maxsize=None)
def _cheetah_density(xml: str) -> float:
    """The uniform geom density that gives the standard cheetah its total mass of 14."""
    from dm_control import mujoco
    from dm_control.suite import common
    root = ET.fromstring(xml)
    for comp in root.iter("compiler"):
        comp.attrib.pop("settotalmass", None)
    physics = mujoco.Physics.from_xml_string(ET.tostring(root, encoding="unicode"), common.ASSETS)
    raw = float(physics.model.body_mass.sum())     # at MuJoCo's default density, 1000
    physics.free()
    return 1000.0 * CHEETAH_TOTAL_MASS / raw


def cheetah_torso_length(xml, factor: float) -> str:
    """Scales the cheetah's torso length by ``factor``; thighs and head move with its ends."""
    factor = _check_factor("torso_length", factor)
    xml = xml.decode() if isinstance(xml, bytes) else str(xml)
    density = _cheetah_density(xml)
    root = ET.fromstring(xml)
    h0 = CHEETAH_TORSO_HALF_LENGTH
    torso = _find(root, "geom", "torso")
    if _floats(torso.get("fromto")) != [-h0, 0, 0, h0, 0, 0]:
        raise ValueError("geom torso is not the standard dm_control cheetah torso")
    h = factor * h0
    torso.set("fromto", _fmt([-h, 0, 0, h, 0, 0]))
    head = _find(root, "geom", "head")
    x, y, z = _floats(head.get("pos"))
    head.set("pos", _fmt([x + (h - h0), y, z]))
    for name, sign in (("bthigh", -1.0), ("fthigh", 1.0)):
        body = _find(root, "body", name)
        bx, by, bz = _floats(body.get("pos"))
        if abs(bx - sign * h0) > 1e-9:
            raise ValueError(f"body {name} is not at the torso's end")
        body.set("pos", _fmt([sign * h, by, bz]))
    for comp in root.iter("compiler"):
        comp.attrib.pop("settotalmass", None)
    default = root.find("default")
    if default is None:
        raise ValueError("the cheetah model has no <default> section")
    geom_default = default.find("geom")
    if geom_default is None:
        geom_default = ET.SubElement(default, "geom")
    geom_default.set("density", repr(density))
    return ET.tostring(root, encoding="unicode")


# parameter name -> editor (the keys are embodiment parameter names in envs/registry.py)
XML_EDITORS: Dict[str, Callable[[object, float], str]] = {
    "foot_length": walker_foot_length,
    "torso_length": cheetah_torso_length,
}
