"""The ``vilc`` command."""

from __future__ import annotations

import argparse
import sys

from vilc.protocol.keys import DEFAULT_ENDPOINT


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vilc", description="vilc tools: first move, Duplo pipeline, benchmarks.")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="the first move: a simulated Panda driven through the client, with a plot")
    d.add_argument("--out", default="vilc-demo", help="folder for the plot, picture and telemetry")
    d.add_argument("--realtime", action="store_true", help="run the simulator at wall-clock pace (default lockstep)")
    d.add_argument("--connect", help="use a running vilc-server at this endpoint instead of starting one")
    r = sub.add_parser("record", help="record a robot's telemetry to an MCAP file")
    r.add_argument("--out", required=True, help="the .mcap file to write")
    r.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    r.add_argument("--robot", default="panda")
    r.add_argument("--connect", default=DEFAULT_ENDPOINT, help="the server's endpoint")
    r.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    b = sub.add_parser("bench", help="timings of the running system beside a baseline of the same run "
                       "(libfranka: the FR3 backend against franky-sim, in a private network namespace; inertia: when "
                       "inertia shaping stays stable; router: through the Control PC's router over TLS; faults: how "
                       "fast a dead client or server is noticed; fuzz: hostile messages on every key while a client "
                       "holds the arm; sim: the lockstep clock's simulated seconds per wall second, and vilc duplo's phases)")
    b.add_argument("what", choices=["loop", "skills", "record", "model", "router", "libfranka", "inertia", "faults",
                                    "fuzz", "sim", "view", "all"], nargs="?", default="loop")
    b.add_argument("--seconds", type=float, default=20.0)
    b.add_argument("--json", dest="json_path", help="also write the results to this file")
    b.add_argument("--messages", type=int, default=100_000, help="fuzz: hostile messages to send (default 100000)")
    b.add_argument("--rate", type=float, default=1000.0, help="fuzz: messages a second (default 1000; 0: as fast as "
                   "the server answers)")
    b.add_argument("--seed", type=int, default=0, help="fuzz: the seed of the message sequence (default 0)")
    b.add_argument("--workers", type=int, default=0, help="sim: the small vilc duplo run's workers (default: the number "
                   "of cores)")
    b.add_argument("--set", dest="server_settings", action="append", default=[], metavar="KEY=VALUE",
                   help="loop, skills, model: a setting for every server the benchmark starts, as vilc-server --set "
                   "(repeatable), e.g. --set spin_us=900 to compare a spin against the default")
    b.add_argument("--markdown-from", metavar="JSON", help="measure nothing: print the targets table of an earlier "
                   "run's --json file")
    c = sub.add_parser("certs", help="a lab's certificates for two machines: the CA, the Control PC's, and commander / "
                       "viewer certificates (docs/two_machines.md)")
    c.add_argument("folder", help="the lab's certificate folder (made if missing; an existing CA in it is reused)")
    c.add_argument("--host", action="append", default=[], help="the Control PC's host name or IP address, as the "
                   "workstations connect to it (repeatable): makes FOLDER/server/")
    c.add_argument("--commander", action="append", default=[], metavar="NAME", help="a commander's certificate: "
                   "FOLDER/commander-NAME/ (repeatable)")
    c.add_argument("--viewer", action="append", default=[], metavar="NAME", help="a viewer's certificate: "
                   "FOLDER/viewer-NAME/ (repeatable)")
    c.add_argument("--days", type=int, default=825, help="validity of the new certificates (default 825 days)")
    c.add_argument("--force", action="store_true", help="replace certificate folders that exist")
    rt = sub.add_parser("router", help="the Control PC's Zenoh router as a process beside vilc-server (the primary "
                        "way is vilc-server --router; docs/two_machines.md)")
    rt.add_argument("--listen", action="append", default=[], help="network endpoint, e.g. tls/10.0.0.1:7447 (repeatable)")
    rt.add_argument("--connect", action="append", default=[], help="the server's loopback endpoint (default "
                    "tcp/127.0.0.1:7447)")
    rt.add_argument("--tls-dir", help="the Control PC's certificate folder (vilc certs DIR --host ...: DIR/server)")
    rt.add_argument("--robot", default="panda", help="the robot whose keys the access control names")
    rt.add_argument("--insecure", action="store_true", help="allow a network endpoint without TLS (warned)")
    rt.add_argument("--link-lease-ms", type=int, help="Zenoh's link lease [ms] (default 1000)")
    vw = sub.add_parser("view", help="the arm live in a web page (or a recording played back); --control: an "
                        "operator's controls")
    from vilc.tools.view import add_arguments as view_arguments  # argparse only: viser loads when it runs

    view_arguments(vw)
    sub.add_parser("duplo", help="the thesis's experiment: teach, execute, train, evaluate (vilc duplo --help)",
                   add_help=False)
    sub.add_parser("rl", help="RL on the impedance from imitation: sweep, train, evaluate, report (vilc rl --help; "
                              "the rl extra)", add_help=False)
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "rl":
        from vilc.tools.rl import run as rl_run

        return rl_run.main(argv[1:])
    if argv and argv[0] == "duplo":
        from vilc.tools.duplo import experiment

        return experiment.main(argv[1:])
    args = parser.parse_args(argv)
    if args.command == "demo":
        from vilc.tools import demo

        return demo.run(args.out, args.realtime, args.connect)
    if args.command == "record":
        from vilc.tools import record

        return record.run(args.out, args.duration, args.robot, args.connect, args.compression)
    if args.command == "certs":
        from vilc.tools import certs

        return certs.run(args.folder, args.host, args.commander, args.viewer, args.days, args.force)
    if args.command == "router":
        from vilc.tools import router

        return router.run(args.tls_dir, args.listen, args.connect or [DEFAULT_ENDPOINT], args.robot, args.insecure,
                          args.link_lease_ms)
    if args.command == "view":
        from vilc.tools import view

        return view.run(args)
    if args.command == "bench" and args.what == "view":  # what a vilc view page costs the tick (not in "all")
        from vilc.tools.view import bench as view_bench

        return view_bench.run(args.seconds, args.json_path)
    if args.command == "bench":
        from vilc.tools import bench

        return bench.run(args.what, args.seconds, args.json_path, args.markdown_from, fuzz_messages=args.messages,
                         seed=args.seed, fuzz_rate=args.rate, workers=args.workers,
                         server_settings=args.server_settings)
    return 2


if __name__ == "__main__":
    sys.exit(main())
