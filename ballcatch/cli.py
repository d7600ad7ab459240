"""``ballcatch``: the command line of the whole system.

Subcommands: ``up`` (start a router and the services, optionally inject throws), ``throw``
(inject one throw into a running system), ``campaign`` (N seeded throws, results to a
folder), ``endurance`` (a long campaign watched for leaks and backlogs), ``bench``
(benchmarks printing figures and JSON), ``router``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from ballcatch.argtypes import non_negative_int, positive_float, positive_int, scale_or_auto
from ballcatch.launcher import BACKENDS, Launch
from ballcatch.overrides import add_override_flags, check_conditions, overrides_from
from ballcatch.topology import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    DEFAULT_ROUTER,
    LOCAL_SECRETS,
    ROLES,
    RUN_DIR,
)
from schemas.errors import BallCatchError
from schemas.keys import Keys
from schemas.throw import ExplicitThrow
from services.builder import PROFILES
from services.netutil import endpoint_host
from services.world import WorldConfig
from services.zenoh_config import ZenohArgs, add_zenoh_flags, build_config, zenoh_args_from


def _up(ns: argparse.Namespace) -> int:
    from ballcatch.launcher import (
        ServiceSpec,
        available,
        free_udp_port,
        router_config,
        secure_folder,
        service_config,
        start_router,
        start_services,
        with_backend,
    )
    signal.signal(signal.SIGTERM, _interrupt)  # systemd stop = Ctrl-C: services in order
    # and Ctrl-C itself, even where it came in ignored (a background job of a script: an
    # ignored SIGINT stays ignored across exec, and `kill -INT` then did nothing)
    signal.signal(signal.SIGINT, _interrupt)
    if ns.backend == "c4g" and ns.clock != "lockstep":
        from schemas.errors import ConfigError

        raise ConfigError("--backend c4g runs in lockstep only (the emulator's axes are the "
                          "simulator's); drop --clock wall")
    if ns.backend == "c4g-robot" and ns.clock != "wall":
        from schemas.errors import ConfigError

        raise ConfigError("--backend c4g-robot drives a real C4G every 2 ms: use --clock wall")
    if ns.secure is None and not ns.insecure and ns.role == "all" and not ns.no_router:
        from ballcatch.security import local_credentials

        ns.secure = local_credentials(Path(ns.run_dir))  # made once, kept for later runs
        print(f"credentials: {ns.secure / 'all'} (sessions log in; --insecure: none)")
    if ns.secure is None and not ns.insecure and ns.role != "all":
        _refuse_open_lab_link(ns)
    if ns.secure is not None:
        secure_folder(ns.secure, ns.role)  # missing, or another version's rules: fail here
    ov = overrides_from(ns, ns.profile)  # a bad field fails here, named, not in a log
    check_conditions(ns.conditions)
    run_dir = Path(ns.run_dir) / time.strftime("%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    services = [s for s in ROLES[ns.role] if available(s)]
    if ns.record is None:
        services = [s for s in services if s != "dashboard"]
    services = with_backend(services, ns.backend)
    # lockstep across hosts: every participant of the whole system (a real C4G has no
    # simulator, and runs on the wall clock, where nobody waits for anyone)
    everyone = with_backend([s for s in ROLES["all"] if ns.backend != "c4g-robot" or s != "sim"],
                            ns.backend)
    endpoint = f"tcp/{ns.host}:{ns.port}"
    configs = {name: conf for name in services
               if (conf := service_config(ns.secure, ns.role, name)) is not None}
    if ns.time_scale is not None and ns.clock != "wall":
        from schemas.errors import ConfigError

        raise ConfigError("--time-scale slows the wall clock: it needs --clock wall")
    spec = ServiceSpec(endpoint, clock=ns.clock, robot=ns.robot, backend=ns.backend,
                       time_scale=ns.time_scale,
                       c4g_port=free_udp_port() if ns.backend == "c4g" else None,
                       participants=everyone if ns.role != "all" else (),
                       sim_set=ns.sim_set, record=ns.record, configs=configs,
                       service_configs=dict(ov.configs), conditions=ns.conditions,
                       profile=ns.profile, world=ov.world_file, world_set=ov.world_set,
                       service_sets=ov.sets_by_service())
    launch = Launch(run_dir)
    watch: Any = None  # the session that watches the simulator's pace (--clock wall)
    print(f"run folder: {run_dir}")
    try:
        if not ns.no_router:
            router_argv: list[str] = []
            conf = router_config(run_dir, ns.role, ns.router_config, ns.secure)
            if conf is not None:
                router_argv += ["--config", str(conf)]
            for e in ns.router_connect:
                router_argv += ["--connect", e]
            try:  # a lab file brings its own listen endpoints
                start_router(launch, ns.host, ns.port, router_argv,
                             listen=ns.router_config is None)
            except RuntimeError as exc:
                print(exc)
                return 1
        start_services(launch, spec, services)
        print("started: " + ", ".join(services), flush=True)
        if ns.clock == "wall" and "sim" in services:
            watch = _watch_sim_clock(ns, endpoint)
        if ns.throws == 0:
            if "sim" in services:  # the host that serves throws: say when one can start
                _wait_ready(ns, launch, [s for s in services if s != "dashboard"], endpoint)
            return _wait_forever(launch)
        # across hosts the throw needs every lockstep participant, not only this host's
        expected = sorted(set(services) | (set(everyone) if ns.role != "all" else set()))
        return _inject(ns, launch, [s for s in expected if s != "dashboard" and available(s)],
                       endpoint)
    except KeyboardInterrupt:
        return 0
    finally:
        if watch is not None:
            watch.close()
        codes = launch.stop()
        bad = {n: c for n, c in codes.items() if c not in (0, None, -15)}
        print("stopped" + (f" (exit codes {bad})" if bad else ""), flush=True)


def _watch_sim_clock(ns: argparse.Namespace, endpoint: str) -> Any:
    """Warn at the console when the simulator falls behind the wall clock.

    :func:`~ballcatch.launcher.watch_sim_clock` on an operator session; returns the session
    to close (None: no router to watch through).
    """
    import zenoh

    from ballcatch.launcher import service_config, watch_sim_clock

    conf = build_config(ZenohArgs(mode="client", connect=(endpoint,),
                                  config=service_config(ns.secure, ns.role, "operator")))
    try:
        return watch_sim_clock(conf, Keys(ns.robot), lambda line: print(line, flush=True))
    except zenoh.ZError:
        return None


class StartupFailed(BallCatchError):
    """A service exited (while the system was starting, or later)."""


def _check_children(launch: Launch) -> None:
    """Raise for the first child that has exited, with the last error line of its log.

    Checked every 0.2 s while starting and running: a config error that only a service
    can see (a port it cannot bind) reaches the console in well under a second.

    Raises:
        StartupFailed: naming the service, its exit code and what its log says.
    """
    from services.log import read_events

    dead = [n for n in launch.dead() if n != "router"] or launch.dead()
    if not dead:
        return
    name = dead[0]
    code = launch.procs[name].poll()
    log = launch.run_dir / f"{name}.log"
    why = "no log"
    if log.is_file():
        events = [e for e in read_events(log) if e.get("level") in ("error", "critical")]
        if events:
            e = events[-1]
            why = str(e.get("error") or e.get("msg"))
        else:
            lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            why = lines[-1] if lines else "empty log"
    raise StartupFailed(f"{name} exited (code {code}): {why} (log: {log})")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _wait_forever(launch: Launch) -> int:
    print("running; Ctrl-C stops everything")
    while True:
        time.sleep(0.2)
        _check_children(launch)  # any child that exits: named, with its last error


LOOPBACK_HOSTS = ("localhost", "::1")


def _off_host(endpoint: str) -> bool:
    """An endpoint (``proto/host:port``) that reaches beyond this machine's loopback."""
    host = endpoint_host(endpoint)
    return not (host.startswith("127.") or host in LOOPBACK_HOSTS)


def _refuse_open_lab_link(ns: argparse.Namespace) -> None:
    """A lab role whose router reaches the lab network needs ``--secure`` (or ``--insecure``).

    Without credentials every session on the lab network could publish any key (issue 30
    item 6). A role whose router stays on loopback (e.g. ``control-pc-nosim`` with a real
    C4G and the camera on this PC) has nobody else to keep out and may run without.

    Raises:
        ConfigError: naming the endpoints that reach the lab network.
    """
    from schemas.errors import ConfigError

    endpoints: list[str] = []
    if not ns.no_router:
        if ns.router_config is None:
            endpoints.append(f"tcp/{ns.host}:{ns.port}")
        elif Path(ns.router_config).is_file():
            from ballcatch.launcher import load_lab_config

            lab = load_lab_config(Path(ns.router_config))
            for part in ("listen", "connect"):
                try:
                    eps = json.loads(lab.get_json(f"{part}/endpoints")) or []
                except Exception as exc:  # zenoh's own ZError
                    raise ConfigError(f"--router-config {ns.router_config}: {exc}") from exc
                endpoints += [e for e in eps if isinstance(e, str)]
        endpoints += list(ns.router_connect)
    exposed = [e for e in endpoints if _off_host(e)]
    if exposed:
        raise ConfigError(
            f"--role {ns.role}: the router reaches the lab network ({', '.join(exposed)}) "
            "without authentication: give --secure DIR (credentials of `python -m "
            "ballcatch.security --out DIR`), or --insecure to run open on purpose")


def _operator_config(ns: argparse.Namespace, endpoint: str) -> Any:
    """The Zenoh config of this launcher's own session (the operator's, when secure)."""
    from ballcatch.launcher import service_config

    return build_config(ZenohArgs(mode="client", connect=(endpoint,),
                                  config=service_config(ns.secure, ns.role, "operator")))


def _wait_ready(ns: argparse.Namespace, launch: Launch, services: list[str],
                endpoint: str) -> None:
    """Until every service started here is alive: "running" then means a throw can start.

    On a loaded machine the last service (the estimator) comes up seconds after its
    process started; a throw injected in between flew without it (the simulator now waits
    for it too, :class:`sim_service.node._Readiness`).
    """
    import zenoh

    from ballcatch.throw_client import wait_alive

    with zenoh.open(_operator_config(ns, endpoint)) as session:
        wait_alive(session, Keys(ns.robot), services, timeout_s=120.0,
                   check=lambda: _check_children(launch))


def _inject(ns: argparse.Namespace, launch: Launch, services: list[str], endpoint: str) -> int:
    """Inject ``ns.throws`` seeded throws into the running system and print each result."""
    import zenoh

    from ballcatch.throw_client import request_throw, result_line, wait_alive

    keys = Keys(ns.robot)
    conf = _operator_config(ns, endpoint)
    outcomes: dict[str, int] = {}
    with zenoh.open(conf) as session:
        wait_alive(session, keys, [s for s in services if s != "dashboard"], timeout_s=120.0,
                   check=lambda: _check_children(launch))
        for i in range(ns.throws):
            dead = launch.dead()
            if dead:
                print(f"service(s) exited: {dead}; see {launch.run_dir}")
                return 1
            r = request_throw(session, keys, seed=ns.seed + i)
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
            print(result_line(r), flush=True)
    n = ns.throws
    caught = outcomes.get("caught", 0)
    intercepted = caught + outcomes.get("intercepted", 0)
    print(f"{n} throws: {caught} caught ({caught / n:.0%}), {intercepted} intercepted "
          f"({intercepted / n:.0%}), {outcomes.get('missed', 0)} missed")
    if ns.record is not None:
        print(f"rerun recording: {ns.record}")
    return 0


THROW_FLAGS = {"distance": "--distance", "flight_time": "--flight-time",
               "arrival_y": "--arrival-y", "arrival_z": "--arrival-z",
               "release_height": "--release-height"}
THROW_DEFAULTS = {"distance": 6.2, "flight_time": 0.8, "arrival_y": 0.0, "arrival_z": 1.3,
                  "release_height": 1.8}


def explicit_throw(ns: argparse.Namespace) -> ExplicitThrow | None:
    """The throw the flags describe: None for ``--seed``; refused before anything runs.

    Raises:
        ConfigError: ``--seed`` with throw fields, a field out of its range (the flag and
            the range named), or a throw no pitcher can throw (its release speed).
    """
    from pydantic import ValidationError

    from schemas.errors import ConfigError
    from sim_service.throws import ThrowGenerator

    given = {k: getattr(ns, k) for k in THROW_FLAGS if getattr(ns, k) is not None}
    if ns.seed is not None:
        if given:
            flags = ", ".join(THROW_FLAGS[k] for k in given)
            raise ConfigError(f"--seed {ns.seed} draws the whole throw from the campaign's "
                              f"distribution; it cannot be combined with {flags}: give one "
                              "or the other")
        return None
    fields = {**THROW_DEFAULTS, **given}
    try:
        explicit = ExplicitThrow(**fields)
    except ValidationError as exc:
        err = exc.errors()[0]
        name = str(err["loc"][0]) if err["loc"] else "?"
        lo = hi = None
        info = ExplicitThrow.model_fields.get(name)
        for m in info.metadata if info is not None else ():
            lo = getattr(m, "ge", lo)
            hi = getattr(m, "le", hi)
        allowed = f"expected {lo:g} to {hi:g}" if lo is not None and hi is not None \
            else err["msg"]
        raise ConfigError(f"{THROW_FLAGS.get(name, name)} {fields.get(name)}: {allowed}")\
            from None
    # raises for an impossible throw (in the standard world: the simulator checks its own)
    ThrowGenerator(world=WorldConfig()).explicit(**explicit.model_dump())
    return explicit


def _open_first(tries: list[ZenohArgs]) -> Any:
    """The first of ``tries`` that opens a session.

    Raises:
        ConfigError: none did: no router there (the last one's endpoints named).
    """
    import zenoh

    from schemas.errors import ConfigError

    why = "no endpoint"
    for attempt in tries:
        try:
            return zenoh.open(build_config(attempt))
        except zenoh.ZError as exc:
            why = str(exc).split(" at ")[0]
    last = tries[-1]
    where = ", ".join(last.connect) or f"the endpoints of {last.config}"
    raise ConfigError(f"cannot reach a Zenoh router at {where} (--connect): is "
                      f"`ballcatch up` (or deploy/local.sh) running? ({why})")


def _throw(ns: argparse.Namespace) -> int:
    from ballcatch.throw_client import request_throw, result_line

    explicit = explicit_throw(ns)
    zargs = zenoh_args_from(ns)
    if not zargs.connect and zargs.config is None and zargs.mode == "client":
        zargs = ZenohArgs(zargs.mode, (DEFAULT_ROUTER,), zargs.listen, zargs.config)
    tries = [zargs]
    local = LOCAL_SECRETS / "operator.json5"  # what `ballcatch up` made here
    if zargs.config is None and local.is_file():  # log in as the local operator; a router
        # started with --insecure refuses a login, so then try without one
        tries.insert(0, ZenohArgs(zargs.mode, zargs.connect, zargs.listen, local))
    session = _open_first(tries)
    with session:
        r = request_throw(session, Keys(ns.robot), seed=ns.seed, explicit=explicit,
                          timeout_s=ns.timeout)
    print(r.model_dump_json() if ns.json else result_line(r))
    return 0


def _bench(ns: argparse.Namespace) -> int:
    from ballcatch.bench import main as bench

    result = bench.run(ns.what, ns)
    print(json.dumps(result, indent=None if ns.json else 2))
    return 0


def _router(ns: argparse.Namespace) -> int:
    from services import router

    argv: list[str] = []
    for e in ns.listen:
        argv += ["--listen", e]
    for e in ns.connect:
        argv += ["--connect", e]
    if ns.config is not None:
        argv += ["--config", str(ns.config)]
    return router.main(argv)


def _campaign(ns: argparse.Namespace) -> int:
    from ballcatch.campaign import main_campaign

    return main_campaign(ns)


def _endurance(ns: argparse.Namespace) -> int:
    from ballcatch.endurance import main_endurance

    return main_endurance(ns)


def _add_inspection(sub: Any) -> None:
    """``topics``, ``record``, ``replay``, ``view`` (ballcatch.topics, mcap_log, view)."""
    from ballcatch import mcap_log, topics, view

    to = sub.add_parser("topics", help="list / echo KEY / hz KEY on a running system")
    topics.add_arguments(to)
    to.set_defaults(func=topics.main_topics)
    rc = sub.add_parser("record", help="record the bus into an MCAP file (JSON, schemas)")
    mcap_log.add_record_arguments(rc)
    rc.set_defaults(func=mcap_log.record_main)
    rp = sub.add_parser("replay", help="replay a recording through a fresh estimator and "
                        "controller, compared with the recorded outputs")
    mcap_log.add_replay_arguments(rp)
    rp.set_defaults(func=mcap_log.main_replay)
    vi = sub.add_parser("view", help="open the simulated world in MuJoCo's viewer")
    view.add_arguments(vi)
    vi.set_defaults(func=view.main_view)


CONDITIONS_HELP = ("JSON5 conditions of the throws and the scene (distance_m, flight_time_s, "
                   "arrival_y_m, arrival_z_m, release_height_m, light_scale, blur_px, "
                   "pixel_noise, frame_drop_prob, ball_radius_m: a number or [lo, hi] drawn "
                   "per seed), e.g. deploy/conditions/stress.json5; docs/config.md "
                   "(default: the standard campaign)")


def build_parser() -> argparse.ArgumentParser:
    """The ``ballcatch`` argument parser."""
    from ballcatch.topics import describe_zenoh_flags
    from estimator_service import offline

    p = argparse.ArgumentParser(prog="ballcatch", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    up = sub.add_parser("up", help="start a router and the services on this machine")
    up.add_argument("--role", choices=tuple(ROLES), default="all",
                    help="which services this machine runs: all (default, one machine), or "
                    "its part of a two-PC lab (docs/two_pcs.md)")
    up.add_argument("--clock", choices=("lockstep", "wall"), default="lockstep",
                    help="lockstep (deterministic, default) or wall (real time)")
    up.add_argument("--time-scale", type=positive_float, default=None,
                    help="with --clock wall: the common clock runs this fast (0.2: five "
                    "times slower than the wall, for a machine that cannot render in real "
                    "time); default 1")
    up.add_argument("--throws", type=non_negative_int, default=0,
                    help="inject N seeded throws, then stop (default 0: run until Ctrl-C)")
    up.add_argument("--seed", type=int, default=0,
                    help="seed of the first throw; throw i gets seed + i (default 0)")
    up.add_argument("--record", type=Path, default=None,
                    help="write a Rerun recording to this .rrd file (runs the dashboard; "
                    "default: none)")
    up.add_argument("--run-dir", default=RUN_DIR,
                    help="parent folder of the run folder RUN_DIR/<time>/ with the logs "
                    f"(default {RUN_DIR})")
    up.add_argument("--host", default=DEFAULT_HOST,
                    help=f"router listen address (default {DEFAULT_HOST})")
    up.add_argument("--port", type=int, default=DEFAULT_PORT,
                    help=f"router listen port (default {DEFAULT_PORT})")
    up.add_argument("--router-connect", action="append", default=[],
                    help="endpoint of the other host's router, e.g. "
                    f"tls/192.168.10.12:{DEFAULT_PORT} (repeatable; default none)")
    up.add_argument("--no-router", action="store_true", help="use a router started elsewhere")
    up.add_argument("--router-config", type=Path, default=None,
                    help="router JSON5 with the lab's listen/connect endpoints "
                    "(deploy/vision-pc.json5); it must listen on --host:--port too")
    up.add_argument("--secure", type=Path, default=None, metavar="DIR",
                    help="credentials made by python -m ballcatch.security: user/password "
                    "for every session and access control on the router")
    up.add_argument("--insecure", action="store_true",
                    help="no credentials. Role all: by default they are made once in "
                    "RUN_DIR/secrets/ and every session logs in, under the access control; "
                    "a lab role whose router reaches the lab network refuses to start "
                    "without --secure unless this is given")
    up.add_argument("--robot", default="smartsix",
                    help="robot name: every key is bc/<robot>/... (default smartsix)")
    up.add_argument("--sim-set", action="append", default=[], metavar="FIELD=VALUE",
                    help="simulator config override, e.g. camera.pixel_noise_sigma=0 (repeatable; "
                    "fields, "
                    "units and ranges: docs/config.md)")
    up.add_argument("--backend", choices=BACKENDS, default="mujoco",
                    help="robot backend of the bridge: c4g drives the simulated robot over "
                    "C4G Open through the C4G emulator (free loopback UDP port, lockstep); "
                    "c4g-robot drives a real C4G in real time (--clock wall, the C4G's "
                    "address in the bridge's --service-config, deploy/bridge-c4g.json5); "
                    "default mujoco")
    up.add_argument("--profile", choices=PROFILES, default="best",
                    help="best (default): this project's estimator and controller; paper: "
                    "the paper's method (docs/paper_profile.md)")
    add_override_flags(up)
    up.add_argument("--conditions", type=Path, default=None, metavar="FILE",
                    help=CONDITIONS_HELP)
    up.set_defaults(func=_up)

    th = sub.add_parser("throw", help="inject one throw into a running system")
    add_zenoh_flags(th)
    describe_zenoh_flags(th, local_default=True)
    th.add_argument("--robot", default="smartsix",
                    help="robot name: every key is bc/<robot>/... (default smartsix)")
    th.add_argument("--seed", type=int, default=None,
                    help="draw the whole throw from the campaign's distribution with this "
                    "seed; not with the explicit fields below (default: an explicit throw "
                    "from their defaults)")
    th.add_argument("--distance", type=float, default=None,
                    help="[m] release to the goal plane along x, 2-15 (default 6.2)")
    th.add_argument("--flight-time", type=float, default=None,
                    help="[s] release to the goal plane, 0.3-2 (default 0.8)")
    th.add_argument("--arrival-y", type=float, default=None,
                    help="[m] arrival on the goal plane, -2..2 (default 0)")
    th.add_argument("--arrival-z", type=float, default=None,
                    help="[m] arrival height on the goal plane, 0.2-2.5 (default 1.3)")
    th.add_argument("--release-height", type=float, default=None,
                    help="[m] release height, 0.5-3 (default 1.8)")
    th.add_argument("--timeout", type=positive_float, default=300.0,
                    help="[s] wait this long for the throw's result (default 300)")
    th.add_argument("--json", action="store_true",
                    help="print the ThrowResult as one line of JSON")
    th.set_defaults(func=_throw)

    ca = sub.add_parser("campaign", help="N seeded throws; results.jsonl and summary.json")
    ca.add_argument("--throws", type=positive_int, default=20, help="throws (default 20)")
    ca.add_argument("--seed", type=int, default=0,
                    help="seed of the first throw; throw i gets seed + i (default 0)")
    ca.add_argument("--out", type=Path, default=Path("runs/campaign"),
                    help="folder for results.jsonl, summary.json, report.md and the "
                    "figures (default runs/campaign)")
    ca.add_argument("--profile", choices=PROFILES, default="best",
                    help="best (default): this project's estimator and controller; paper: "
                    "the paper's method (docs/paper_profile.md)")
    ca.add_argument("--in-process", action="store_true", help="all services in this process")
    ca.add_argument("--record", type=Path, default=None,
                    help="write a Rerun recording to this .rrd file (default: none)")
    ca.add_argument("--sim-set", action="append", default=[], metavar="FIELD=VALUE",
                    help="simulator config override, e.g. camera.pixel_noise_sigma=0 (repeatable; "
                    "fields, "
                    "units and ranges: docs/config.md)")
    ca.add_argument("--backend", choices=("mujoco", "c4g"), default="mujoco",
                    help="robot backend of the bridge: mujoco (default), or c4g: over C4G "
                    "Open via the emulator")
    ca.add_argument("--workers", type=int, default=None,
                    help="with --in-process: worker processes, each running whole throws "
                    "(default: the machine's cores; 1 with --record); same results")
    ca.add_argument("--ray", default=None, metavar="ADDRESS",
                    help="with --in-process: run the throws on a Ray cluster (auto, "
                    "HOST:PORT, or local for a private instance here; pip install "
                    "'.[cluster]'); --workers actors (default: the cluster's CPUs)")
    ca.add_argument("--conditions", type=Path, default=None, metavar="FILE",
                    help=CONDITIONS_HELP)
    add_override_flags(ca)
    ca.set_defaults(func=_campaign)

    en = sub.add_parser("endurance", help="a long multi-process campaign watched for memory "
                        "growth and message backlogs (endurance.json)")
    en.add_argument("--throws", type=int, default=500, help="throws (default 500)")
    en.add_argument("--seed", type=int, default=5000,
                    help="seed of the first throw; throw i gets seed + i (default 5000)")
    en.add_argument("--out", type=Path, default=Path("runs/endurance"),
                    help="folder for endurance.json and the run's logs (default "
                    "runs/endurance)")
    en.add_argument("--profile", choices=PROFILES, default="best",
                    help="best (default) or paper: the estimator and controller profile")
    en.add_argument("--warmup", type=int, default=50,
                    help="throws before memory is judged (default 50)")
    en.add_argument("--window", type=int, default=25,
                    help="throws per median, at the start and at the end (default 25)")
    en.add_argument("--max-growth-pct", type=float, default=10.0,
                    help="[%%] largest accepted growth of a service's resident memory, end "
                    "median against start median (default 10)")
    en.set_defaults(func=_endurance)

    be = sub.add_parser("bench", help="benchmarks (figures and JSON)")
    be.add_argument("what", choices=("transport", "sim", "vision", "release", "estimator", "loop",
                                     "c4g", "campaign", "shutdown", "realtime"),
                    help="which benchmark (docs/benchmarks.md)")
    be.add_argument("--json", action="store_true", help="one line of JSON")
    be.add_argument("--n", type=int, default=0,
                    help="samples / throws / shutdown: stops per service (0: default)")
    be.add_argument("--seconds", type=float, default=10.0,
                    help="[s] loop and c4g: how long to run (default 10)")
    be.add_argument("--first-seed", type=int, default=0,
                    help="release: first throw seed (0-99 are the ones `bench vision` uses); "
                    "campaign: first seed (0: 1000)")
    be.add_argument("--throws", type=int, default=0,
                    help="campaign: throws (0: 20); realtime: throws (0: 10)")
    be.add_argument("--seed", type=int, default=7000,
                    help="realtime: the first throw's seed (default 7000)")
    be.add_argument("--time-scale", type=scale_or_auto, default="auto",
                    help="realtime: the time scale of the wall-clock run, 0.01-1, or auto "
                    "(default): the largest at which the simulator keeps its pace here")
    be.add_argument("--profile", choices=PROFILES, default="best",
                    help="realtime: the estimator and controller profile (default best)")
    be.add_argument("--sim-set", action="append", default=[], metavar="FIELD=VALUE",
                    help="sim, vision, release: simulator config override, e.g. "
                    "camera.detail_supersample=0 (repeatable; docs/config.md)")
    be.add_argument("--flights", type=Path, default=None, metavar="FILE.json",
                    help="estimator: only the bench on recorded real flights (the format of "
                    "../shared/data/flights/spindoe-dev.json; docs/benchmarks.md)")
    be.add_argument("--workers", type=int, default=None,
                    help="campaign, release, vision, realtime (its lockstep run): worker "
                    "processes (default: the machine's cores; the figures do not depend on it)")
    be.set_defaults(func=_bench)

    es = sub.add_parser("estimate", help="the estimator on recorded observations (JSON lines)")
    offline.add_arguments(es)
    es.set_defaults(func=offline.main_estimate)

    _add_inspection(sub)

    ro = sub.add_parser("router", help="run a Zenoh router")
    add_zenoh_flags(ro)
    describe_zenoh_flags(ro, local_default=False)
    ro.set_defaults(func=_router)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ballcatch`` console script."""
    ns = build_parser().parse_args(argv)
    # in-process runs render in this process: MuJoCo offscreen on the CPU unless told otherwise
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        return int(ns.func(ns))
    except BallCatchError as exc:
        print(f"ballcatch: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a folder that cannot be written, a port taken, ...
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"ballcatch: cannot use{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
