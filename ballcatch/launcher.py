"""``ballcatch up``: a Zenoh router and every service as its own process on this machine.

Each service's log goes into the run folder; Ctrl-C (or the end of ``--throws``) stops them
all with SIGTERM, then SIGKILL for any that has not exited within the grace period.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcatch.builders import BUILDERS, lockstep_rounds
from ballcatch.topology import SERVICE_MODULES
from services.process import LAUNCHER_PID_ENV
from services.world import world_args

BACKENDS = ("mujoco", "c4g", "c4g-robot")
"""Robot backends of the bridge: the simulator's robot over Zenoh; the C4G Open link to the
C4G emulator backed by the simulator (lockstep); the C4G Open link to a real C4G (or the
stand-alone emulator, :mod:`robot_bridge.c4g.standalone`) in real time."""


def with_backend(services: list[str], backend: str) -> list[str]:
    """The services of a run with robot ``backend``: ``c4g`` adds the C4G emulator.

    The emulator's axes are the simulator's robot and it talks UDP to the bridge's
    server on loopback, so both must run on this host.

    Raises:
        ConfigError: an unknown backend, or ``c4g`` without the simulator and the bridge.
    """
    from schemas.errors import ConfigError

    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if backend == "mujoco":
        return list(services)
    if backend == "c4g-robot":
        if "sim" in services:
            raise ConfigError("--backend c4g-robot drives a real C4G: run a role without the "
                              "simulator (e.g. control-pc-nosim)")
        return list(services)
    if not {"sim", "bridge"} <= set(services):
        raise ConfigError("--backend c4g: the simulator and the bridge must run on this host "
                          "(the C4G emulator links them over loopback UDP)")
    out = list(services)
    out.insert(out.index("sim") + 1, "c4g_emulator")
    return out


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` right now (the C4G Open link of one run)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def backend_args(name: str, backend: str, c4g_port: int | None) -> list[str]:
    """Extra flags of service ``name`` for robot ``backend`` (C4G: server and emulator port).

    ``c4g-robot``: the bridge's C4G server address is the lab's, from its service config
    (``c4g.host``, ``c4g.port``; ``deploy/bridge-c4g.json5``) unless ``c4g_port`` is given.
    """
    if backend == "c4g-robot" and name == "bridge":
        port = [] if c4g_port is None else ["--set", f"c4g.port={c4g_port}"]
        return ["--set", "backend=c4g", *port]
    if backend != "c4g" or c4g_port is None:
        return []
    if name == "bridge":
        return ["--set", "backend=c4g", "--set", "c4g.host=127.0.0.1",
                "--set", f"c4g.port={c4g_port}"]
    if name == "c4g_emulator":
        return ["--set", "server_host=127.0.0.1", "--set", f"server_port={c4g_port}"]
    return []


def available(name: str) -> bool:
    """True when the service's package can be run with ``python -m``."""
    mod = SERVICE_MODULES[name]
    main = f"{mod}.__main__" if "." not in mod else mod
    try:
        return importlib.util.find_spec(main) is not None
    except ModuleNotFoundError:
        return False


def rounds_arg(services: list[str]) -> str:
    """The ``--participants`` flag of the simulator for the services that run."""
    rounds = [",".join(n for n in r if n in services) for r in lockstep_rounds()]
    return "|".join(rounds)


def wait_port(host: str, port: int, timeout_s: float = 20.0) -> bool:
    """Wait until something accepts TCP connections on host:port."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.1)
    return False


def secure_folder(secure_dir: Path, role: str) -> Path:
    """The credential folder of ``role`` made by ``python -m ballcatch.security``.

    Raises:
        ConfigError: the folder or its router config is missing.
    """
    from schemas.errors import ConfigError

    folder = secure_dir / role
    if not (folder / "router.json5").is_file():
        raise ConfigError(f"--secure {secure_dir}: no {role}/router.json5 (generate it with "
                          "python -m ballcatch.security --out DIR)")
    from ballcatch.security import check_folder

    check_folder(folder, role)  # rules of an older version would deny newer streams
    return folder


def service_config(secure_dir: Path | None, role: str, name: str) -> Path | None:
    """The client config (credentials) of one service, or None when not secured.

    Raises:
        ConfigError: secured, but the service has no config in the role's folder.
    """
    from schemas.errors import ConfigError

    if secure_dir is None:
        return None
    path = secure_folder(secure_dir, role) / f"{name}.json5"
    if not path.is_file():
        raise ConfigError(f"--secure {secure_dir}: no {role}/{name}.json5")
    return path


def load_lab_config(lab_config: Path) -> Any:
    """A ``--router-config`` file as zenoh reads it (a ``zenoh.Config``).

    Raises:
        ConfigError: naming the file, when zenoh cannot read it.
    """
    import zenoh

    from schemas.errors import ConfigError

    try:
        return zenoh.Config.from_file(str(lab_config))
    except Exception as exc:  # zenoh's own ZError on bad JSON5
        raise ConfigError(f"--router-config {lab_config}: {exc}") from exc


def router_config(run_dir: Path, role: str, lab_config: Path | None,
                  secure_dir: Path | None) -> Path | None:
    """The router's config file: the lab file's endpoints, with the role's credentials.

    Without ``secure_dir`` this is ``lab_config`` itself (or None). With it, the role's
    ``router.json5`` gets the absolute paths of its dictionary and TLS files and, when
    ``lab_config`` is given, that file's listen and connect endpoints; the result is
    written into the run folder (mode 0600: it holds the router's password).

    Raises:
        ConfigError: a file is missing or unreadable.
    """
    from schemas.errors import ConfigError

    if lab_config is not None and not lab_config.is_file():
        raise ConfigError(f"--router-config {lab_config}: no such file")
    if secure_dir is None:
        return lab_config
    from ballcatch.security import relocate
    from services.router import PEERS_FILE

    folder = secure_folder(secure_dir, role).resolve()
    conf = relocate(json.loads((folder / "router.json5").read_text()), folder)
    if lab_config is not None:
        lab = load_lab_config(lab_config)
        for part in ("listen", "connect"):  # endpoints, timeouts, retry: all of it
            conf[part] = {k: v for k, v in json.loads(lab.get_json(part)).items()
                          if v is not None}
    path = run_dir / "router.json5"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(conf, f, indent=2)
    peers = folder / PEERS_FILE  # beside the config, the router checks its links with it
    if peers.is_file():
        (run_dir / PEERS_FILE).write_bytes(peers.read_bytes())
    return path


@dataclass
class Launch:
    """The processes of one run."""

    run_dir: Path
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
        """Start one process with its log in the run folder."""
        log = open(self.run_dir / f"{name}.log", "wb")  # noqa: SIM115 - lives with the process
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", *argv], stdout=log, stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {}), LAUNCHER_PID_ENV: str(os.getpid())},
            start_new_session=True,  # Ctrl-C reaches the launcher only: it stops them in order
        )

    def dead(self) -> list[str]:
        """Names of processes that have exited."""
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def stop(self, grace_s: float = 5.0) -> dict[str, int | None]:
        """SIGTERM the services, then the router; SIGKILL whatever outlives ``grace_s``."""
        self._terminate([n for n in self.procs if n != "router"], grace_s)
        self._terminate([n for n in self.procs if n == "router"], grace_s)
        return {n: p.returncode for n, p in self.procs.items()}

    def _terminate(self, names: list[str], grace_s: float) -> None:
        for n in names:
            if self.procs[n].poll() is None:
                self.procs[n].send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for n in names:
            p = self.procs[n]
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


ENV = {"MUJOCO_GL": "egl"}
"""Environment added to every service (offscreen rendering on the CPU)."""


@dataclass(frozen=True)
class ServiceSpec:
    """How the services of one run are started: one place for every launcher.

    ``ballcatch up``, multi-process campaigns, the loop benchmark and the system tests all
    build their command lines here, so a flag added to one is there for all.
    """

    endpoint: str  # the router every service connects to
    clock: str = "lockstep"  # "lockstep" or "wall"
    robot: str | None = None  # key prefix (None: the services' default)
    time_scale: float | None = None  # --time-scale of every service (None: their default)
    backend: str = "mujoco"
    c4g_port: int | None = None  # the C4G Open UDP port (backend c4g)
    participants: Sequence[str] = ()  # lockstep participants (empty: the services started)
    profile: str | None = None  # every service's --profile ("best"/"paper"; None: theirs)
    world: Path | None = None  # every service's --world file (None: the standard world)
    world_set: Sequence[str] = ()  # every service's --world-set overrides
    service_sets: Mapping[str, Sequence[str]] = field(default_factory=dict)  # per-service --set
    sim_set: Sequence[str] = ()  # --set overrides of the simulator
    record: Path | None = None  # the dashboard's --save file
    configs: Mapping[str, Path] = field(default_factory=dict)  # per-service --config (Zenoh)
    service_configs: Mapping[str, Path] = field(default_factory=dict)  # --service-config
    extra: Mapping[str, Sequence[str]] = field(default_factory=dict)  # per-service flags
    conditions: Path | None = None  # the simulator's --conditions file (None: standard)

    def argv(self, name: str, started: Sequence[str] = ()) -> list[str]:
        """``python -m`` arguments of service ``name`` (``started``: the run's services)."""
        argv = [SERVICE_MODULES[name], "--connect", self.endpoint, "--clock", self.clock]
        if self.robot is not None:
            argv += ["--robot", self.robot]
        if self.time_scale is not None:
            argv += ["--time-scale", str(self.time_scale)]
        argv += backend_args(name, self.backend, self.c4g_port)
        if name in self.configs:
            argv += ["--config", str(self.configs[name])]
        if name in self.service_configs:
            argv += ["--service-config", str(self.service_configs[name])]
        if name == "sim":  # (the simulator ignores the participants with --clock wall)
            argv += ["--participants", rounds_arg(list(self.participants or started))]
            argv += [f"--set={s}" for s in self.sim_set]
            if self.conditions is not None:
                argv += ["--conditions", str(self.conditions)]
        if name in BUILDERS and self.profile is not None:
            argv += ["--profile", self.profile]
        argv += [f"--set={s}" for s in self.service_sets.get(name, ())]
        argv += world_args(self.world, list(self.world_set))
        if name == "dashboard" and self.record is not None:
            argv += ["--save", str(self.record)]
        return argv + list(self.extra.get(name, ()))


def start_router(launch: Launch, host: str, port: int, argv: Sequence[str] = (),
                 listen: bool = True) -> None:
    """Start the Zenoh router and wait until it accepts connections on host:port.

    ``listen``: add ``--listen tcp/host:port`` (a lab config file brings its own).

    Raises:
        RuntimeError: the router did not come up (its log is in the run folder).
    """
    full = ["services.router", *argv]
    if listen:
        full += ["--listen", f"tcp/{host}:{port}"]
    launch.start("router", full)
    if not wait_port(host, port):
        raise RuntimeError(f"router did not come up on tcp/{host}:{port}; "
                           f"see {launch.run_dir}/router.log")


def start_services(launch: Launch, spec: ServiceSpec, services: Sequence[str],
                   env: Mapping[str, str] | None = None) -> None:
    """Start each of ``services`` (in order) as its own process, as ``spec`` says."""
    for name in services:
        launch.start(name, spec.argv(name, services), env={**ENV, **(env or {})})


def start_system(run_dir: Path, spec: ServiceSpec, services: Sequence[str],
                 env: Mapping[str, str] | None = None) -> Launch:
    """A loopback router on ``spec.endpoint`` and ``services``: the processes of one run.

    On failure whatever was started is stopped before the error propagates.
    """
    host, port = spec.endpoint.split("/", 1)[1].rsplit(":", 1)
    launch = Launch(run_dir)
    try:
        start_router(launch, host, int(port))
        start_services(launch, spec, services, env)
    except BaseException:
        launch.stop()
        raise
    return launch


class ClockLagWarning:
    """One console line when the simulator falls behind the (scaled) wall clock.

    In ``--clock wall`` the simulator reports its pace once a second in its health
    (``rt_factor_permille``: simulated seconds per clock second x1000; ``realtime_resync``:
    how often it skipped ahead, :meth:`sim_service.node.SimNode.serve_realtime`). A run
    whose simulator cannot keep up judges throws on a world that jumps; this says so, with
    a ``--time-scale`` that would fit, at most once every ``every_s`` seconds.
    """

    def __init__(self, every_s: float = 30.0, keep_up_permille: int = 950,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Warn below ``keep_up_permille`` of the clock's pace or at a new resync."""
        self.every_s = every_s
        self.keep_up_permille = keep_up_permille
        self.clock = clock
        self._last: float | None = None
        self._resyncs = 0

    def line(self, counters: Mapping[str, int]) -> str | None:
        """The warning for one health report of the simulator, or None (on pace, or said)."""
        rt, scale = counters.get("rt_factor_permille"), counters.get("time_scale_permille")
        if rt is None or scale is None:  # lockstep, or no full second reported yet
            return None
        resyncs = counters.get("realtime_resync", 0)
        behind = rt < self.keep_up_permille or resyncs > self._resyncs
        self._resyncs = max(self._resyncs, resyncs)
        now = self.clock()
        if not behind or (self._last is not None and now - self._last < self.every_s):
            return None
        self._last = now
        pace = max(rt, 1) / 1000.0
        fit = max(0.01, int(100 * 0.8 * pace * scale / 1000.0) / 100)  # 20 % headroom
        return (f"warning: the simulator falls behind the wall clock: {pace:.0%} of its pace "
                f"at --time-scale {scale / 1000:g} (lag {counters.get('lag_max_ms', 0)} ms, "
                f"{resyncs} skips ahead so far); throws are judged on a world that jumps. "
                f"Try --time-scale {fit:g} (or lockstep, the default)")


def watch_sim_clock(conf: Any, keys: Any, say: Callable[[str], None],
                    warning: ClockLagWarning | None = None) -> Any:
    """Subscribe to the simulator's health; ``say`` each :class:`ClockLagWarning` line.

    ``conf`` is the ``zenoh.Config`` of the session to open, ``keys`` the robot's
    :class:`~schemas.keys.Keys`. Returns the session (close it to stop watching).
    """
    import zenoh

    from schemas.errors import BallCatchError
    from schemas.health import ServiceHealth
    from services.codec import decode

    warn = warning or ClockLagWarning()

    def on_health(sample: zenoh.Sample) -> None:
        try:
            health = decode(ServiceHealth, sample.payload.to_bytes())
        except BallCatchError:
            return
        line = warn.line(health.counters)
        if line is not None:
            say(line)

    session = zenoh.open(conf)
    session.declare_subscriber(keys.health("sim"), on_health)
    return session
