"""The XML document QTM answers ``getparameters`` with.

``<QTM_Parameters_Ver_X><General>..<The_3D>..<The_6D>..``: bodies and labels indexed by
order, which is the order of the data in every frame; each 6D body with its marker points,
and the Euler angle definition (:data:`EULER_AXES`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from xml.sax.saxutils import escape

#: QTM's default Euler definition: rotations about X, rotated Y, rotated Z (degrees).
EULER_AXES = ("X", "Y", "Z")


def parameters_xml(groups: frozenset[str], *, version: str, capture_rate_hz: float, bodies: Sequence[str],
                   markers: Sequence[str], body_points_mm: Mapping[str, Sequence[Sequence[float]]],
                   axis_upwards: str = "+Z") -> str:
    """The parameters of ``groups`` (``all`` = every group; groups without content here are
    left out) for a client speaking protocol ``version``; ``axis_upwards``: the QTM world's up
    axis (``<The_3D><AxisUpwards>``)."""
    every = "all" in groups
    parts = [f"<QTM_Parameters_Ver_{version}>"]
    if every or "general" in groups:
        parts.append(f"<General><Frequency>{capture_rate_hz:g}</Frequency>"
                     f"<Capture_Time>0</Capture_Time><Start_On_External_Trigger>false</Start_On_External_Trigger>"
                     f"</General>")
    if every or "3d" in groups:
        parts.append(f"<The_3D><AxisUpwards>{escape(axis_upwards)}</AxisUpwards>"
                     f"<CalibrationTime>2026-01-01 00:00:00</CalibrationTime><Labels>{len(markers)}</Labels>")
        for i, name in enumerate(markers):
            parts.append(f"<Label><Name>{escape(name)}</Name><RGBColor>{(i * 0x3F5F7F) & 0xFFFFFF}</RGBColor>"
                         "<Trajectory_Type>Measured</Trajectory_Type></Label>")
        parts.append("</The_3D>")
    if every or "6d" in groups:
        parts.append(f"<The_6D><Bodies>{len(bodies)}</Bodies>")
        for name in bodies:
            n = escape(name)
            pts = "".join(f'<Point X="{x:.6f}" Y="{y:.6f}" Z="{z:.6f}" Virtual="0" PhysicalId="0" '
                          f'Name="{n} - {k + 1}"/>' for k, (x, y, z) in enumerate(body_points_mm[name]))
            parts.append(f"<Body><Name>{n}</Name><Enabled>true</Enabled>"
                         '<Color R="255" G="0" B="0"/><MaximumResidual>10.000000</MaximumResidual>'
                         "<MinimumMarkersInBody>3</MinimumMarkersInBody><BoneLengthTolerance>10.000000</BoneLengthTolerance>"
                         '<Filter Preset="No filter"/>'
                         f"<Points>{pts}</Points>"
                         '<Data_origin X="0.000000" Y="0.000000" Z="0.000000" Relative_body="0">0</Data_origin>'
                         '<Data_orientation R11="1.000000" R12="0.000000" R13="0.000000" R21="0.000000" '
                         'R22="1.000000" R23="0.000000" R31="0.000000" R32="0.000000" R33="1.000000" '
                         'Relative_body="0">0</Data_orientation></Body>')
        a1, a2, a3 = EULER_AXES
        parts.append(f"<Euler><First>{a1}</First><Second>{a2}</Second><Third>{a3}</Third></Euler>")
        parts.append("</The_6D>")
    parts.append(f"</QTM_Parameters_Ver_{version}>")
    return "".join(parts)
