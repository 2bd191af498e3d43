"""Real SITL firmware processes: ArduCopter (ArduPilot's own physics) and PX4 (SIH quadrotor).

One process per vehicle, each in its own working directory (parameters, logs, console output
kept there), its own home, system id ``i + 1`` and UDP links (see ``../shared/sitl/*/README.md``):

* **ArduCopter** ``-I i``: ``--serial0 udpclient:127.0.0.1:<gcs_port>`` — MAVLink 2 to a ground
  station that listens there (pymavlink ``udpin:127.0.0.1:<gcs_port>``, MAVSDK
  ``udpin://127.0.0.1:<gcs_port>``); ``--serial1 udpclient:127.0.0.1:<observer_port>`` — a second
  link for `sim_bridge.observer.FirmwareObserver` (readiness, the firmware's own positions).
  Its simulator ports are 5501…9005 + 10·i.
* **PX4** instance ``i``: the API link listens on 14580+i and sends to 127.0.0.1:14540+i (pymavlink
  ``udpin:127.0.0.1:<14540+i>``); the observer talks to its ground-station link on 18570+i.

`find_firmware` locates a binary (environment variable, then ``../shared/sitl/`` beside the
repository). `FirmwareFleet` starts the processes, waits until every vehicle is ready to arm
(ArduCopter ≈ 40 s, PX4 a few seconds), and stops them (SIGTERM, then SIGKILL) — as a context
manager, so a pytest fixture or the ``python -m sim_bridge fleet --firmware`` command never
leaves a process behind; at interpreter exit too (``atexit``), and on Linux each process is
also killed by the kernel when the thread that started it dies (``PR_SET_PDEATHSIG``), so not
even a SIGKILLed test run leaves one.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from planning_core.geodesy import geodetic_from_ned

from .observer import FirmwareObserver

log = logging.getLogger("sim_bridge.firmware")

Firmware = Literal["ardupilot", "px4"]
FIRMWARES: tuple[Firmware, ...] = ("ardupilot", "px4")
ENV_VARS: dict[str, str] = {"ardupilot": "CORRIDOR_ARDUPILOT_SITL", "px4": "CORRIDOR_PX4_SITL"}
REPO = Path(__file__).resolve().parent.parent
DEFAULT_PATHS: dict[str, Path] = {
    "ardupilot": REPO.parent / "shared" / "sitl" / "ardupilot" / "arducopter",
    "px4": REPO.parent / "shared" / "sitl" / "px4" / "bin" / "px4"}
PX4_API_LOCAL, PX4_API_REMOTE, PX4_GCS_LOCAL = 14580, 14540, 18570
ARDUPILOT_GCS_BASE, ARDUPILOT_OBSERVER_BASE = 14540, 14640
STOP_GRACE_S = 5.0
_LIVE: set[FirmwareProcess] = set()


def find_firmware(firmware: str, path: str | os.PathLike[str] | None = None) -> Path | None:
    """The SITL binary of ``firmware``: ``path``, else ``$CORRIDOR_<FW>_SITL``, else the shared
    copy at ``../shared/sitl/`` beside the repository. None when not there or not executable."""
    if firmware not in FIRMWARES:
        raise ValueError(f"firmware must be one of {FIRMWARES}, not {firmware!r}")
    cand = Path(path or os.environ.get(ENV_VARS[firmware]) or DEFAULT_PATHS[firmware])
    return cand if cand.is_file() and os.access(cand, os.X_OK) else None


def missing_reason(firmware: str) -> str:
    """Why `find_firmware` finds nothing (for a test's skip message)."""
    where = os.environ.get(ENV_VARS[firmware]) or DEFAULT_PATHS[firmware]
    return (f"real {firmware} SITL binary not found at {where} (set {ENV_VARS[firmware]} to an "
            "executable to run these tests)")


@dataclass(frozen=True)
class Home:
    """A power-up home: WGS-84 degrees, altitude AMSL (m), heading (degrees from north)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    yaw_deg: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Home:
        """From ``LAT,LON,ALT[,YAW]``."""
        parts = [float(x) for x in text.split(",")]
        if len(parts) not in (3, 4):
            raise ValueError(f"home {text!r}: expected LAT,LON,ALT[,YAW]")
        return cls(*parts)

    def offset(self, east_m: float, north_m: float) -> Home:
        """The point ``east_m``/``north_m`` from this one, same altitude and heading."""
        lat, lon = geodetic_from_ned(north_m, east_m, self.lat_deg, self.lon_deg)
        return Home(lat, lon, self.alt_m, self.yaw_deg)


def homes_in_a_row(first: Home, n: int, spacing_m: float = 5.0) -> list[Home]:
    """``n`` homes, vehicle i ``i * spacing_m`` metres east of ``first``."""
    return [first.offset(i * spacing_m, 0.0) for i in range(n)]


def homes_from_mission(mission: Mapping, offset_enu_m: tuple[float, float] = (0.0, 0.0)
                       ) -> list[Home]:
    """Each mission vehicle's home on the ground under its start (mission ENU ``start``, m),
    moved by ``offset_enu_m`` (east, north; m); needs the mission's geodetic ``origin``."""
    o = mission.get("origin")
    if not o:
        raise ValueError("homes from a mission need its geodetic 'origin'")
    ref = Home(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
    return [ref.offset(float(v["start"][0]) + offset_enu_m[0],
                       float(v["start"][1]) + offset_enu_m[1]) for v in mission["vehicles"]]


@dataclass(eq=False)
class FirmwareProcess:
    """One SITL vehicle: its process, working directory and ports.

    ``gcs_port`` is where a ground station listens (``link_url``); ``observer_url`` is the
    observer's own pymavlink-style endpoint. ``params`` (NAME → value) are applied at boot
    (ArduCopter: an extra defaults file; PX4: ``param set`` after start-up, before readiness).
    """

    firmware: Firmware
    index: int
    binary: Path
    home: Home
    workdir: Path
    gcs_port: int
    observer_port: int
    params: Mapping[str, float] = field(default_factory=dict)
    proc: subprocess.Popen | None = None

    @property
    def sysid(self) -> int:
        """MAVLink system id: index + 1."""
        return self.index + 1

    @property
    def console_log(self) -> Path:
        """The process's stdout and stderr."""
        return self.workdir / "console.log"

    def link_url(self, client: str = "pymavlink") -> str:
        """The ground station's URL for this vehicle: pymavlink ``udpin:`` or MAVSDK
        ``udpin://``."""
        sep = "://" if client == "mavsdk" else ":"
        return f"udpin{sep}127.0.0.1:{self.gcs_port}"

    def link(self, client: str = "pymavlink") -> dict:
        """The mission document's ``link`` object (CONTRACTS §1) for this vehicle."""
        return {"url": self.link_url(client), "system_id": self.sysid,
                "autopilot": self.firmware}

    @property
    def observer_url(self) -> str:
        """Where `FirmwareObserver` talks to this vehicle (ArduCopter: it listens; PX4: it sends
        to the ground-station link first)."""
        if self.firmware == "ardupilot":
            return f"udpin:127.0.0.1:{self.observer_port}"
        return f"udpout:127.0.0.1:{self.observer_port}"

    def command(self) -> tuple[list[str], dict[str, str]]:
        """argv and environment of the process."""
        env = dict(os.environ)
        h = self.home
        if self.firmware == "ardupilot":
            defaults = str(self.binary.parent / "copter.parm")
            if self.params:
                extra = self.workdir / "extra.parm"
                extra.write_text("".join(f"{k} {v:g}\n" for k, v in self.params.items()))
                defaults += f",{extra}"
            argv = [str(self.binary), "-w", "--model", "+", "--speedup", "1",
                    f"-I{self.index}", "--sysid", str(self.sysid),
                    "--home", f"{h.lat_deg:.8f},{h.lon_deg:.8f},{h.alt_m:.2f},{h.yaw_deg:g}",
                    "--defaults", defaults,
                    "--serial0", f"udpclient:127.0.0.1:{self.gcs_port}",
                    "--serial1", f"udpclient:127.0.0.1:{self.observer_port}"]
            return argv, env
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx",
                   PX4_SIMULATOR="sihsim", PX4_HOME_LAT=f"{h.lat_deg:.8f}",
                   PX4_HOME_LON=f"{h.lon_deg:.8f}", PX4_HOME_ALT=f"{h.alt_m:.2f}")
        bin_dir = px4_bin_dir(self.binary, self.workdir.parent)
        etc = self.binary.parent.parent / "etc"
        return [str(bin_dir / "px4"), "-d", "-i", str(self.index), str(etc)], env

    def start(self) -> None:
        """Launch the process in its working directory (its own process group)."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        argv, env = self.command()
        (self.workdir / "command.json").write_text(json.dumps({"argv": argv, "home": vars(
            self.home), "params": dict(self.params)}, indent=1))
        out = self.console_log.open("ab")
        try:
            self.proc = subprocess.Popen(argv, cwd=self.workdir, env=env, stdout=out,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True,
                                         preexec_fn=_die_with_parent if os.name == "posix"
                                         and os.uname().sysname == "Linux" else None)
        finally:
            out.close()
        _LIVE.add(self)
        log.info("%s %d: pid %d in %s", self.firmware, self.index, self.proc.pid, self.workdir)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, grace_s: float = STOP_GRACE_S) -> int | None:
        """SIGTERM to its process group, SIGKILL after ``grace_s``; returns the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, sig)
                try:
                    p.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    log.warning("%s %d: pid %d ignored %s", self.firmware, self.index, p.pid,
                                sig.name)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)  # children left in its group (start-up scripts)
        _LIVE.discard(self)
        return p.returncode

    def tail(self, lines: int = 15) -> str:
        """The last lines of the console log (for error messages)."""
        try:
            text = self.console_log.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGKILL when the parent thread dies."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def px4_bin_dir(binary: Path, root: Path) -> Path:
    """A directory of ``px4`` and its ``px4-<module>`` client links, all pointing at ``binary``.

    PX4's start-up scripts call ``px4-param``, ``px4-commander``… from the binary's directory;
    a copy of the firmware whose links became plain files (read-only, not executable) still runs
    through this directory of fresh symbolic links.
    """
    d = root / "px4-bin"
    if (d / "px4").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    for f in binary.parent.iterdir():
        name = f.name
        if name == "px4" or (name.startswith("px4-") and not name.endswith(".sh")):
            (d / name).symlink_to(binary)
        elif name.endswith(".sh"):
            (d / name).symlink_to(f)
    if not (d / "px4").exists():
        (d / "px4").symlink_to(binary)
    return d


def _observer_port(firmware: str, index: int, base: int) -> int:
    return base + index if firmware == "ardupilot" else PX4_GCS_LOCAL + index


class FirmwareFleet:
    """N SITL vehicles of one firmware, started together, each watched by a `FirmwareObserver`.

    Args:
        firmware: "ardupilot" or "px4".
        homes: one `Home` per vehicle (`homes_from_mission`, `homes_in_a_row`).
        binary: the SITL binary (default: `find_firmware`).
        root: parent of the per-vehicle working directories ``vehicle_<sysid>`` (default: a
            fresh temporary directory, removed by `stop` unless ``keep``).
        gcs_base_port: ArduCopter only — vehicle i sends to 127.0.0.1:(base + i). PX4's API link
            is fixed at 14540 + i.
        observer_base_port: ArduCopter only — the observers' ports (base + i).
        params: parameters applied at boot to every vehicle (NAME → value).
    """

    def __init__(self, firmware: Firmware, homes: Sequence[Home], *,
                 binary: str | os.PathLike[str] | None = None, root: Path | None = None,
                 keep: bool = False, gcs_base_port: int = ARDUPILOT_GCS_BASE,
                 observer_base_port: int = ARDUPILOT_OBSERVER_BASE,
                 params: Mapping[str, float] | None = None) -> None:
        found = find_firmware(firmware, binary)
        if found is None:
            raise FileNotFoundError(missing_reason(firmware))
        if not 1 <= len(homes) <= 10:
            raise ValueError("a firmware fleet has 1 to 10 vehicles")
        self.firmware, self.binary = firmware, found
        self.keep = keep or root is not None
        self.root = Path(root) if root else Path(tempfile.mkdtemp(prefix=f"corridor-{firmware}-"))
        gcs = [gcs_base_port + i if firmware == "ardupilot" else PX4_API_REMOTE + i
               for i in range(len(homes))]
        self.vehicles = [FirmwareProcess(firmware, i, found, h, self.root / f"vehicle_{i + 1}",
                                         gcs[i], _observer_port(firmware, i, observer_base_port),
                                         dict(params or {}))
                         for i, h in enumerate(homes)]
        self.observers: list[FirmwareObserver] = []

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self.vehicles)

    def links(self, clients: str | Sequence[str] = "pymavlink") -> list[dict]:
        """Mission ``link`` objects, one per vehicle (one client name or one per vehicle)."""
        names = [clients] * self.n if isinstance(clients, str) else list(clients)
        return [v.link(c) for v, c in zip(self.vehicles, names, strict=True)]

    def start(self) -> FirmwareFleet:
        """Start every process and its observer (does not wait; see `wait_ready`)."""
        try:
            for v in self.vehicles:
                obs = FirmwareObserver(v.observer_url, v.sysid, v.firmware,
                                       log_path=v.workdir / "observed.csv")
                obs.start()
                self.observers.append(obs)
                v.start()
        except BaseException:
            self.stop()
            raise
        return self

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Block until every vehicle is ready to arm (heartbeat, 3-D fix, EKF origin and local
        position, pre-arm checks passed); RuntimeError naming the first one that is not."""
        deadline = time.monotonic() + timeout_s
        pending = list(range(self.n))
        while pending:
            for i in list(pending):
                v, obs = self.vehicles[i], self.observers[i]
                if not v.alive():
                    raise RuntimeError(f"{v.firmware} vehicle {v.sysid} exited with "
                                       f"{v.proc.returncode if v.proc else '?'}:\n{v.tail()}")
                if obs.ready():
                    pending.remove(i)
            if not pending:
                break
            if time.monotonic() > deadline:
                i = pending[0]
                raise RuntimeError(f"{self.firmware} vehicle {i + 1} not ready to arm within "
                                   f"{timeout_s:.0f} s: {self.observers[i].why_not_ready()}\n"
                                   f"{self.vehicles[i].tail()}")
            time.sleep(0.2)
        if self.firmware == "px4":  # "heading estimate not stable" clears shortly after
            for v, obs in zip(self.vehicles, self.observers, strict=True):
                for name, value in v.params.items():
                    if not obs.set_param(name, value):
                        raise RuntimeError(f"px4 vehicle {v.sysid}: {name} = {value} not set")
            time.sleep(2.0)
            self.wait_pending_checks(deadline)

    def wait_pending_checks(self, deadline: float) -> None:
        """Wait (until the monotonic ``deadline``) for pre-arm checks that flicker after boot."""
        while not all(o.ready() for o in self.observers):
            if time.monotonic() > deadline:
                bad = [o.why_not_ready() for o in self.observers if not o.ready()]
                raise RuntimeError(f"{self.firmware}: not ready: {bad}")
            time.sleep(0.2)

    def stop(self) -> None:
        """Stop the observers and every process (SIGTERM, then SIGKILL); idempotent."""
        for obs in self.observers:
            obs.stop()
        for v in self.vehicles:
            code = v.stop()
            if code is not None:
                log.info("%s %d exited with %s", v.firmware, v.index, code)
        if not self.keep:
            shutil.rmtree(self.root, ignore_errors=True)

    def __enter__(self) -> FirmwareFleet:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def describe(self) -> list[str]:
        """One line per vehicle: system id, home, ground-station URL, working directory."""
        return [f"sys {v.sysid} {v.firmware} home {v.home.lat_deg:.7f},{v.home.lon_deg:.7f},"
                f"{v.home.alt_m:.1f} link {v.link_url()} dir {v.workdir}" for v in self.vehicles]


@atexit.register
def _stop_all() -> None:  # never leave a firmware process behind the interpreter
    for p in list(_LIVE):
        p.stop(grace_s=2.0)
