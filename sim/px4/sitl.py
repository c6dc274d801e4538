"""A real PX4 SITL with its SIH simulator: what it takes to start one, read from PX4's own start-up.

The user provides a PX4 SITL ``px4`` binary of their own (PX4 main after v1.17.0-beta1 was
checked), with its ROMFS beside it in ``../etc``; this project contains no PX4 code and builds
none. Given that binary, this module gives:

* the UDP ports of an instance ``i`` (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``):
  the offboard/API link binds ``14580 + i`` and sends to ``14540 + i`` (where ``slung fly``
  listens with ``udpin://``); the GCS link binds ``18570 + i`` (and sends to 14550, PX4's
  default GCS port: nothing here listens there); payload ``14280 + i`` -> ``14030 + i``,
  gimbal ``13030 + i`` -> ``13280 + i``; with SIH the truth link ``19450 + i`` -> ``19410 + i``
  (:mod:`sim.bench.sih_truth`). PX4's MAVLink system id is ``i + 1`` (``rcS``: ``MAV_SYS_ID``).
* a free instance (:func:`choose_instance`): PX4's lock ``/tmp/px4_lock-i`` not held (the
  server's ``fcntl`` lock, ``platforms/posix/src/px4/common/main.cpp``) and every one of the
  instance's ports free; instances 3..9 by default (0 is the one every PX4 user runs, and
  above 9 PX4 folds the offboard port onto 14549).
* the command line (:func:`px4_command`): ``px4 -i I -d -w ROOTFS ETC``, daemon mode (no shell
  on stdin), a working folder of the caller's (a fresh one per run: no ``parameters.bson``,
  every parameter starts from its default and the airframe's), the ROMFS symlinked into it;
* the environment (:func:`px4_environment`): the SIH quadrotor (``PX4_SIMULATOR=sihsim``,
  ``PX4_SIM_MODEL=sihsim_quadx``, ``PX4_SYS_AUTOSTART=10040``, airframe
  ``10040_sihsim_quadx``) and parameters through PX4's own hook: ``rcS`` runs ``param set NAME
  VALUE`` for every ``PX4_PARAM_NAME=VALUE`` in its environment, after the airframe's
  defaults and before the simulator and EKF2 start. Other ``PX4_*`` variables of the caller's
  environment are dropped, so a run does not depend on the shell it was started from.
* the parameter profiles (:data:`PROFILES`): ``vision-only``, the mocap lab
  (:data:`VISION_ONLY_PARAMS`, docs ``interfaces.md``): EKF2 on vision alone, no GPS, no
  magnetometer, so PX4 arms on the app's vision stream or not at all; it is what ``slung fly``'s
  pre-flight wants (it refuses another EKF2 profile, naming each parameter), hence the rig's
  default. ``stock``: PX4's shipped parameters (SIH's GPS, baro and magnetometer; EKF2 does not
  fuse vision, ``EKF2_EV_CTRL`` is 0), which the app refuses unless ``--set-px4-params``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import socket
from dataclasses import dataclass
from pathlib import Path

from app.plumbing.net import port_free

#: The SIH quadrotor airframe of PX4's posix ROMFS (``init.d-posix/airframes/10040_sihsim_quadx``).
SIH_AUTOSTART = 10040
SIH_MODEL = "sihsim_quadx"
#: Instances tried by :func:`choose_instance`.
DEFAULT_INSTANCES = tuple(range(3, 10))
#: The quadrotor airframe whose simulator is ``simulator_mavlink`` (PX4's simulator MAVLink
#: interface, the project's :mod:`sim.px4.hil`): ``init.d-posix/airframes/10016_none_iris``;
#: ``px4-rc.simulator`` runs ``px4-rc.mavlinksim`` for it (not SIH, not Gazebo, not jMAVSim).
HIL_AUTOSTART = 10016
HIL_MODEL = "none_iris"
#: PX4's server lock (``main.cpp``: ``LOCK_FILE_PATH + '-' + instance``).
LOCK_FILE = "/tmp/px4_lock-{}"
#: PX4's client socket (``px4_daemon/sock_protocol.cpp``), left behind when the server stops.
SOCKET_FILE = "/tmp/px4-sock-{}"
#: PX4 console lines the rig waits for (``main.cpp``, ``Commander.cpp``).
STARTED_LINE = r"Startup script returned successfully"
START_FAILED_LINE = r"Startup script returned with return value|ERROR \[init\]"
READY_LINE = r"Ready for takeoff"

#: The vision-only lab profile (armed on vision alone, docs ``interfaces.md``): EKF2 fuses external
#: vision position, velocity and yaw (EV_CTRL 15) with vision as the height reference (HGT_REF 3),
#: no GNSS (GPS_CTRL 0), no magnetometer (MAG_TYPE 5 None); the vehicle has neither
#: (SYS_HAS_GPS / SYS_HAS_MAG 0, so the arming checks do not ask for them) and SIH simulates
#: neither (SENS_EN_GPSSIM / SENS_EN_MAGSIM 0). Every name exists in PX4 main after v1.17.0-beta1
#: (``src/modules/ekf2/params_*.yaml``, ``module.yaml``, ``src/lib/systemlib/system_params.c``,
#: ``src/modules/simulation/sensor_*_sim/parameters.c``).
VISION_ONLY_PARAMS: dict[str, str] = {
    "EKF2_EV_CTRL": "15",
    "EKF2_GPS_CTRL": "0",
    "EKF2_HGT_REF": "3",
    "EKF2_MAG_TYPE": "5",
    "SYS_HAS_MAG": "0",
    "SYS_HAS_GPS": "0",
    "SENS_EN_GPSSIM": "0",
    "SENS_EN_MAGSIM": "0",
}
PROFILES: dict[str, dict[str, str]] = {"vision-only": VISION_ONLY_PARAMS, "stock": {}}
DEFAULT_PROFILE = "vision-only"

_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


@dataclass(frozen=True)
class Px4Ports:
    """The UDP ports of PX4 instance ``instance`` (module docstring)."""

    instance: int

    @property
    def offboard_local(self) -> int:
        return 14580 + self.instance

    @property
    def offboard_remote(self) -> int:
        """Where PX4 sends its offboard/API link: the app's ``udpin://`` port."""
        return 14540 + self.instance if self.instance <= 9 else 14549

    @property
    def gcs_local(self) -> int:
        return 18570 + self.instance

    @property
    def payload_local(self) -> int:
        return 14280 + self.instance

    @property
    def gimbal_local(self) -> int:
        return 13030 + self.instance

    @property
    def sih_local(self) -> int:
        return 19450 + self.instance

    @property
    def sih_remote(self) -> int:
        """Where PX4 sends SIH's truth (HIL_STATE_QUATERNION): :mod:`sim.bench.sih_truth` listens."""
        return 19410 + self.instance

    @property
    def simulator_tcp(self) -> int:
        """Where PX4's ``simulator_mavlink`` connects as a TCP client (``px4-rc.mavlinksim``:
        ``4560 + px4_instance``): a :class:`sim.px4.hil.HilSimulator` for this instance listens there."""
        return 4560 + self.instance

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://127.0.0.1:{self.offboard_remote}"

    def all_udp(self) -> tuple[int, ...]:
        """Every port PX4 binds, and the two it sends to that the rig listens on."""
        return (self.offboard_local, self.gcs_local, self.payload_local, self.gimbal_local, self.sih_local,
                self.offboard_remote, self.sih_remote)


def _udp_port_free(port: int) -> bool:
    return port_free(port, socket.SOCK_DGRAM, "0.0.0.0")


def px4_lock_held(instance: int) -> bool:
    """True when a PX4 server of ``instance`` holds its lock file (it is running)."""
    path = LOCK_FILE.format(instance)
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return False
    except PermissionError:
        return True  # another user's PX4: treat as taken
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno in (errno.EACCES, errno.EAGAIN):
            return True
        raise
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def instance_problem(instance: int) -> str | None:
    """Why ``instance`` cannot be used now (a PX4 runs it, a port is taken), or None."""
    if not 0 <= instance <= 9:
        return f"instance {instance}: outside 0..9 (above 9 PX4 folds the offboard port onto 14549)"
    if px4_lock_held(instance):
        return f"instance {instance}: a PX4 runs it ({LOCK_FILE.format(instance)} is locked)"
    busy = [p for p in Px4Ports(instance).all_udp() if not _udp_port_free(p)]
    if busy:
        return f"instance {instance}: UDP port(s) {', '.join(map(str, busy))} in use"
    return None


def choose_instance(candidates=DEFAULT_INSTANCES, problem=None) -> int:
    """The first instance of ``candidates`` that is free (``problem(i)``, default
    :func:`instance_problem`, says None); RuntimeError saying why none is."""
    problem = problem or instance_problem
    why = []
    for i in candidates:
        p = problem(i)
        if p is None:
            return i
        why.append(p)
    raise RuntimeError("no free PX4 instance: " + "; ".join(why))


def check_binary(px4: str | os.PathLike, hil: bool = False) -> tuple[Path, Path]:
    """(the px4 binary, its ROMFS ``etc`` folder), both resolved; ValueError saying what is wrong.
    ``hil``: the build must have the airframe for the simulator MAVLink interface
    (:data:`HIL_AUTOSTART`) instead of the SIH quadrotor."""
    p = Path(px4).expanduser()
    if not p.is_file():
        raise ValueError(f"PX4 binary {str(p)!r}: no such file (give the px4 binary of your "
                         "own PX4 SITL)")
    if not os.access(p, os.X_OK):
        raise ValueError(f"PX4 binary {str(p)!r}: not executable")
    p = p.resolve()
    etc = p.parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise ValueError(f"PX4 binary {str(p)}: no ROMFS beside it ({etc}/init.d-posix/rcS missing; "
                         "give the binary of a PX4 SITL build folder)")
    if hil:
        if not (etc / "init.d-posix" / "airframes" / f"{HIL_AUTOSTART}_{HIL_MODEL}").is_file():
            raise ValueError(f"PX4 build {p.parent.parent}: no quadrotor airframe for simulator_mavlink "
                             f"(etc/init.d-posix/airframes/{HIL_AUTOSTART}_{HIL_MODEL})")
        return p, etc
    if not (etc / "init.d-posix" / "airframes" / f"{SIH_AUTOSTART}_{SIH_MODEL}").is_file():
        raise ValueError(f"PX4 build {p.parent.parent}: no SIH quadrotor airframe "
                         f"(etc/init.d-posix/airframes/{SIH_AUTOSTART}_{SIH_MODEL})")
    return p, etc


def px4_command(px4: Path, etc: Path, instance: int, rootfs: Path) -> list[str]:
    """``px4 -i I -d -w ROOTFS ETC`` (daemon mode, working folder ROOTFS, ROMFS ETC)."""
    return [str(px4), "-i", str(int(instance)), "-d", "-w", str(rootfs), str(etc)]


def check_param(name: str, value) -> tuple[str, str]:
    """(NAME, VALUE) as PX4's ``param set`` takes them; ValueError naming the defect."""
    n = str(name).strip()
    v = str(value).strip()
    if not _PARAM_NAME.match(n):
        raise ValueError(f"PX4 parameter name {name!r}: expected upper-case letters, digits and _ (at most 16)")
    if not _NUMBER.match(v):
        raise ValueError(f"PX4 parameter {n}: value {value!r} is not a number")
    return n, v


def parse_param_assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE`` -> (NAME, VALUE), checked."""
    name, eq, value = str(text).partition("=")
    if not eq:
        raise ValueError(f"PX4 parameter {text!r}: expected NAME=VALUE")
    return check_param(name, value)


def parse_param_assignments(texts) -> dict[str, str]:
    """Each ``NAME=VALUE`` of ``texts`` (``--px4-param``, repeatable) -> {NAME: VALUE}, checked;
    a later one of the same name wins."""
    return dict(parse_param_assignment(t) for t in texts)


def read_param_file(path: str | os.PathLike) -> dict[str, str]:
    """A parameter file: one ``NAME VALUE`` or ``NAME=VALUE`` a line, or QGroundControl's
    ``.params`` export (tab-separated ``SYSID COMPID NAME VALUE TYPE``); ``#`` starts a comment."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ValueError(f"PX4 parameter file {str(p)!r}: {e.strerror or e}") from None
    out: dict[str, str] = {}
    for k, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace("=", " ", 1).split() if "=" in line else line.split()
        if len(parts) == 5 and parts[0].isdigit() and parts[1].isdigit():
            parts = parts[2:4]
        if len(parts) != 2:
            raise ValueError(f"{p}:{k}: expected NAME VALUE, NAME=VALUE or a QGroundControl .params line, got {raw!r}")
        try:
            n, v = check_param(*parts)
        except ValueError as e:
            raise ValueError(f"{p}:{k}: {e}") from None
        out[n] = v
    return out


def px4_environment(base: dict[str, str], params: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` without its ``PX4_*`` variables, plus the SIH quadrotor's and ``PX4_PARAM_NAME=VALUE``
    for each parameter (PX4's ``rcS`` sets them after the airframe's defaults)."""
    env = {k: v for k, v in base.items() if not k.startswith("PX4_")}
    env.update(PX4_SIMULATOR="sihsim", PX4_SIM_MODEL=SIH_MODEL, PX4_SYS_AUTOSTART=str(SIH_AUTOSTART))
    for name, value in (params or {}).items():
        n, v = check_param(name, value)
        env[f"PX4_PARAM_{n}"] = v
    return env


def px4_hil_environment(base: dict[str, str], params: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` without its ``PX4_*`` variables, plus the airframe for the simulator MAVLink
    interface (``PX4_SYS_AUTOSTART`` :data:`HIL_AUTOSTART`: ``rcS`` takes it before any model
    name) and ``PX4_PARAM_NAME=VALUE`` for each parameter (e.g. the bench airframe,
    :data:`sim.px4.hil_airframe.AIRFRAME_FILE` read with :func:`read_param_file`)."""
    env = {k: v for k, v in base.items() if not k.startswith("PX4_")}
    env["PX4_SYS_AUTOSTART"] = str(HIL_AUTOSTART)
    for name, value in (params or {}).items():
        n, v = check_param(name, value)
        env[f"PX4_PARAM_{n}"] = v
    return env


def expects_gps(params: dict[str, str]) -> bool:
    """Whether PX4 with ``params`` has a GPS (so it reports "Ready for takeoff" on its own)."""
    return params.get("SYS_HAS_GPS", "1") not in ("0", "0.0") and params.get("SENS_EN_GPSSIM", "1") not in ("0", "0.0")


#: What a build without PX4's replay module (a reduced board configuration) is missing: ``rcS``
#: calls ``replay tryapplyparams`` (non-zero: not in replay mode, the simulator starts) and, as
#: its last line, ``replay trystart``; without ``px4-replay`` the latter returns 127, the
#: start-up script fails and PX4's ``main`` exits (``platforms/posix/src/px4/common/main.cpp``:
#: it waits for the exit only after a script that returned 0).
REPLAY_STANDIN = """#!/bin/sh
# Stand-in for PX4's replay client, absent from this PX4 build (written by slung): not in
# replay mode (tryapplyparams fails, as PX4's own without a replay file), nothing to start.
case " $* " in
  *" trystart "*) exit 0 ;;
  *) exit 1 ;;
esac
"""


def replay_standin(px4: Path, folder: Path) -> Path | None:
    """When the build of ``px4`` has no ``px4-replay`` client, write :data:`REPLAY_STANDIN` as
    ``folder/px4-replay`` and return ``folder`` (to put on PX4's PATH: PX4 puts its own bin
    folder first, so the stand-in is found only for what the build lacks); None when the build
    has its own."""
    if (Path(px4).parent / "px4-replay").exists():
        return None
    folder.mkdir(parents=True, exist_ok=True)
    f = folder / "px4-replay"
    f.write_text(REPLAY_STANDIN)
    f.chmod(0o755)
    return folder
