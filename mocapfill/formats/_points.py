"""Which recorded points are markers, by name: shared by the formats that store a model's
outputs and computed points beside the markers (C3D, the legacy Vicon ASCII export). Only markers
are filled; the others are kept as they are."""
from __future__ import annotations

# Plug-in Gait's output names (LHipAngles, LAbsAnkleAngle, LHipMoment, LHipPower,
# LGroundReactionForce, ...): in a C3D they are listed in POINT:ANGLES etc.; in a file without
# such groups the name is all there is
OUTPUT_SUFFIXES = ("Angles", "Angle", "Moment", "Moments", "Power", "Powers", "Force", "Forces")


def is_model_output(name: str) -> bool:
    return name.endswith(OUTPUT_SUFFIXES)


def is_virtual(name: str, present: set[str]) -> bool:
    """A point computed from the markers: a centre of mass, a joint centre *JC, or one of a
    segment's origin and axis points (_axis_points)."""
    return (name.upper().startswith(("CENTREOFMASS", "CENTEROFMASS")) or (len(name) > 2 and name.endswith("JC"))
            or _axis_points(present, name))


def _axis_points(present: set[str], name: str) -> bool:
    """Whether `name` is one of a segment's origin and axis points: PO/PA/PL/PP (Plug-in Gait) or
    P0..P3 / P1..P3 beside a P (the Oxford foot model), all present."""
    if len(name) < 3:
        return False
    stem, last = name[:-1], name[-1]
    if last in "OALP" and all(stem + c in present for c in "OALP"):
        return True
    return last in "0123" and all(stem + c in present for c in "123") and (stem + "0" in present or stem in present)
