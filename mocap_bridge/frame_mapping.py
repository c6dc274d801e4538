"""Configured bodies -> QTM's 6D bodies or labelled markers, and a QTM data packet ->
:class:`~slung_wire.mocap_types.MocapFrame` (untracked bodies kept, with ``tracked = False``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from slung_wire.mocap_types import ROLE_LOAD, BodySample, MocapFrame
from mocap_bridge.config import BridgeConfig, BridgeConfigError
from mocap_bridge.errors import BridgeConfigReason
from mocap_bridge.qtm_frames import qtm_pose_to_world, qtm_position_mm_to_world_m
from mocap_bridge.qtm_parameters import QtmParameters

KIND_6D = "6d"
KIND_3D = "3d"
KIND_ABSENT = "absent"  # a configured load body QTM does not serve: published untracked


@dataclass(frozen=True)
class ResolvedBody:
    role: str
    kind: str  # KIND_6D, KIND_3D or KIND_ABSENT
    index: int  # position in QTM's 6D body list or 3D label list


def resolve_bodies(cfg: BridgeConfig, params: QtmParameters) -> tuple[ResolvedBody, ...]:
    """Map every configured name to a 6D body or a labelled marker; BridgeConfigError if absent,
    except the load's (a bare vehicle flies without one): it is published with ``tracked =
    False`` in every frame (:data:`KIND_ABSENT`), and the flight app decides whether it needs it."""
    out, missing = [], []
    for spec in cfg.bodies:
        if spec.qtm_name in params.bodies_6d:
            out.append(ResolvedBody(spec.role, KIND_6D, params.bodies_6d.index(spec.qtm_name)))
        elif spec.qtm_name in params.labels_3d:
            out.append(ResolvedBody(spec.role, KIND_3D, params.labels_3d.index(spec.qtm_name)))
        elif spec.role == ROLE_LOAD:
            out.append(ResolvedBody(spec.role, KIND_ABSENT, -1))
        else:
            missing.append(f"{spec.role}={spec.qtm_name}")
    if missing:
        raise BridgeConfigError(
            f"not in QTM's parameters: {', '.join(missing)}; QTM serves 6D bodies {list(params.bodies_6d)} "
            f"and labelled 3D markers {list(params.labels_3d)}", reason=BridgeConfigReason.BODY_NOT_IN_QTM)
    return tuple(out)


class FrameMapper:
    """QTM data packet -> :class:`MocapFrame` for one set of resolved bodies."""

    def __init__(self, resolved: tuple[ResolvedBody, ...], params: QtmParameters):
        self.resolved = resolved
        self.n6 = len(params.bodies_6d)
        self.n3 = len(params.labels_3d)
        self.needs_6d = any(r.kind == KIND_6D for r in resolved)
        self.needs_3d = any(r.kind == KIND_3D for r in resolved)

    @property
    def components(self) -> list[str]:
        return (["6dres"] if self.needs_6d else []) + (["3dres"] if self.needs_3d else [])

    def to_frame(self, packet, rx_time_ns: int) -> MocapFrame:
        """Raises ValueError (or struct.error) when the packet does not hold what QTM promised."""
        six: list | None = None
        three: list | None = None
        if self.needs_6d:
            got = packet.get_6d_residual()
            if got is None:
                raise ValueError("packet has no 6DRes component")
            info, six = got
            if info.body_count != self.n6 or len(six) != self.n6:
                raise ValueError(f"6DRes has {info.body_count} bodies, QTM's parameters list {self.n6}")
        if self.needs_3d:
            got = packet.get_3d_markers_residual()
            if got is None:
                raise ValueError("packet has no 3DRes component")
            info, three = got
            if info.marker_count != self.n3 or len(three) != self.n3:
                raise ValueError(f"3DRes has {info.marker_count} markers, QTM's parameters list {self.n3} labels")
        bodies = []
        for r in self.resolved:
            if r.kind == KIND_ABSENT:
                bodies.append(BodySample(role=r.role))
                continue
            if r.kind == KIND_6D:
                assert six is not None  # needs_6d: read above
                pos_mm, rot, res = six[r.index]
                pos, quat, tracked = qtm_pose_to_world(pos_mm, rot.matrix)
                residual = float(res.residual)
            else:
                assert three is not None  # needs_3d: read above
                m = three[r.index]
                pos = qtm_position_mm_to_world_m((m.x, m.y, m.z))
                quat = (math.nan,) * 4
                tracked = math.isfinite(pos[0])
                residual = float(m.residual)
            if not math.isfinite(residual) or residual < 0.0:
                residual = math.nan
            bodies.append(BodySample(role=r.role, pos_world_m=pos, quat_wxyz=quat, residual_mm=residual, tracked=tracked))
        return MocapFrame(frame_number=int(packet.framenumber), capture_time_us=int(packet.timestamp),
                          bridge_rx_time_ns=rx_time_ns, bodies=tuple(bodies))
