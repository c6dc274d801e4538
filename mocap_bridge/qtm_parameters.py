"""What the bridge reads from QTM's ``getparameters general 6d 3d`` XML."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass


@dataclass(frozen=True)
class QtmParameters:
    """What the bridge needs from QTM's XML parameters."""

    bodies_6d: tuple[str, ...]
    labels_3d: tuple[str, ...]
    frequency_hz: float | None
    axis_upwards: str | None


def parse_parameters(xml_text: bytes | str) -> QtmParameters:
    """Parse ``getparameters general 6d 3d`` XML (ValueError when it is not QTM XML)."""
    if isinstance(xml_text, bytes):
        xml_text = xml_text.decode("utf-8", "replace")
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as e:
        raise ValueError(f"QTM parameters are not valid XML: {e}") from None
    bodies = tuple((b.findtext("Name") or "").strip() for b in root.findall("The_6D/Body"))
    labels = tuple((lab.findtext("Name") or "").strip() for lab in root.findall("The_3D/Label"))
    freq_text = root.findtext("General/Frequency")
    try:
        freq = float(freq_text) if freq_text else None
    except ValueError:
        freq = None
    axis = root.findtext("The_3D/AxisUpwards")
    return QtmParameters(bodies, labels, freq if freq and freq > 0 else None, axis.strip() if axis else None)
