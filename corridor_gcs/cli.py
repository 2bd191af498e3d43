"""`corridor-gcs`: one console command for every part, beside the `python -m` forms.

    corridor-gcs scenario|plan|compare|report ...   = python -m planning_core ...
    corridor-gcs serve|worker|router ...            = python -m gcs_service ...
    corridor-gcs fleet|bench ...                    = python -m sim_bridge ...
    corridor-gcs demo ...                           = python -m corridor_gcs.demo ...

Each subcommand keeps its own options, help (`corridor-gcs plan --help`), output and exit
status.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

PLANNING = ("scenario", "plan", "compare", "report")
SERVICE = ("serve", "worker", "router")
SIMULATOR = ("fleet", "bench")
HELP = """usage: corridor-gcs COMMAND [options]

Ground-station planning for multirotor fleets: plan, certify and fly missions.

planning (python -m planning_core):
  scenario NAME       write a built-in mission (forest, narrow_passage, wall_gap)
  plan MISSION        plan, deconflict and certify every vehicle
  compare MISSION     the seed's Tables 5.1-5.3 on the first vehicle
  report MISSION PLAN figures like the seed's Figures 5.1-5.12

service (python -m gcs_service):
  serve               the HTTP + Zenoh service with its dashboard at http://127.0.0.1:8080/
  worker              a planner node over Zenoh
  router              a Zenoh router for several stations and planner nodes

simulator (python -m sim_bridge):
  fleet               simulated PX4/ArduPilot autopilots on loopback UDP (or real SITL)
  bench               the simulator's real-time factor

demo (python -m corridor_gcs.demo):
  demo                the whole job: service + fleet, plan, fly, figures

`corridor-gcs COMMAND --help` gives each command's options.
"""


def _entry(command: str) -> tuple[Callable[[list[str]], int], str] | None:
    """The `main` of the package that runs `command`, and that package's `python -m` name."""
    if command in PLANNING:
        from planning_core.__main__ import main as planning_main

        return planning_main, "planning_core"
    if command in SERVICE:
        from gcs_service.__main__ import main as service_main

        return service_main, "gcs_service"
    if command in SIMULATOR:
        from sim_bridge.__main__ import main as sim_main

        return sim_main, "sim_bridge"
    return None


def main(argv: list[str] | None = None) -> int:
    """Dispatch `argv` (default: the process's arguments) to the command's package."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(HELP, end="")
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command == "demo":
        from corridor_gcs.demo import main as demo_main

        return int(demo_main(rest) or 0)
    entry = _entry(command)
    if entry is None:
        print(f"corridor-gcs: error: unknown command {command!r}; choose from "
              f"{', '.join((*PLANNING, *SERVICE, *SIMULATOR, 'demo'))}", file=sys.stderr)
        return 2
    fn, _module = entry
    return int(fn([command, *rest]) or 0)


if __name__ == "__main__":
    sys.exit(main())
