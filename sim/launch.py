"""`make run`: the ChangeCal service and the simulated cell with its live 3D view, together.

The service runs as a child process (SQLite under data/ unless DATABASE_URL says otherwise);
the cell talks to it over HTTP through the SDK, exactly as a real robot controller would.
Ctrl-C stops both.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
from collections.abc import Sequence

from changecal.localserver import wait_healthy


def port_taken(host: str, port: int) -> bool:
    """Whether something listens on ``host:port`` already."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
        probe.settimeout(0.5)
        return probe.connect_ex((host, port)) == 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.launch", description=__doc__.split("\n")[0])
    parser.add_argument("--host", default="127.0.0.1", help="address of the service and the view")
    parser.add_argument("--port", type=int, default=8000, help="port of the service")
    parser.add_argument("--view-port", type=int, default=8080, help="port of the 3D view")
    parser.add_argument("--speed", type=float, default=4.0, help="the cell's speed, × real time")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--no-cell", action="store_true", help="run the service alone")
    args = parser.parse_args(argv)

    url = f"http://{args.host}:{args.port}"
    view_url = f"http://{args.host}:{args.view_port}"
    # a port in use would not fail loudly: viser moves to the next free one while the app
    # links to this one (another cell's view), and the service would not start
    taken = [f"{args.port} (the service: PORT=… or --port)"] if port_taken(args.host, args.port) else []
    if not args.no_cell and port_taken(args.host, args.view_port):
        taken.append(f"{args.view_port} (the 3D view: VIEW_PORT=… or --view-port)")
    if taken:
        raise SystemExit("port " + " and ".join(taken) + " is in use on "
                         f"{args.host}: choose another, e.g. make run PORT=8123 VIEW_PORT=8081")
    env = {**os.environ, "CHANGECAL_VIEW_URL": "" if args.no_cell else view_url}
    service = subprocess.Popen(
        [sys.executable, "-m", "changecal.cli", "serve", "--host", args.host,
         "--port", str(args.port), "--log-level", "warning"], env=env)
    try:
        try:
            wait_healthy(url, service)
        except RuntimeError as exc:
            raise SystemExit(str(exc)) from None
        print(f"\n  ChangeCal        {url}        (the browser app)")
        print(f"  API docs         {url}/docs")
        if not args.no_cell:
            print(f"  simulated cell   {view_url}        (the 3D view, learning live)\n")
            from sim import view

            return view.main(["--url", url, "--host", args.host, "--port", str(args.view_port),
                              "--speed", str(args.speed), "--scenario", args.scenario])
        return service.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        if service.poll() is None:
            service.terminate()
            try:
                service.wait(timeout=10)
            except subprocess.TimeoutExpired:
                service.kill()


if __name__ == "__main__":
    raise SystemExit(main())
