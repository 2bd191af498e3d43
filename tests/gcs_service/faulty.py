"""A planner function for tests: faults chosen by the mission name, else the real planner.

name "crash..." → the worker dies with os._exit(3); "hang..." → it sleeps forever;
"slow..." → it sleeps 1 s, then plans; "boom..." → it raises an unexpected exception.
"""

from __future__ import annotations

import os
import time

from gcs_service.jobs import plan_job as real_plan_job


def plan_job(document: dict) -> dict:
    """Inject the fault the mission's name asks for, then (maybe) plan for real."""
    name = str(document.get("name", ""))
    if name.startswith("crash"):
        os._exit(3)
    if name.startswith("hang"):
        time.sleep(3600)
    if name.startswith("boom"):
        raise RuntimeError("secret internal detail")
    if name.startswith("slow"):
        time.sleep(1.0)
    return real_plan_job(document)
