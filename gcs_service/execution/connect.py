"""A run's vehicles and their links: one link per (url, system id), kept across missions and
retired when a vehicle id names another endpoint; the run built from a mission's vehicles;
connecting them (heartbeat, position, EKF origin) and each vehicle's frame (mission ENU → its
local NED)."""

from __future__ import annotations

import asyncio
from typing import Any

from gcs_service import pilot
from gcs_service.errors import ServiceError
from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.run import MissionRun
from gcs_service.links import Clock, VehicleLink
from gcs_service.pilot import AbortError, PilotConfig, VehicleRun
from gcs_service.setpoints import VehicleFrame
from gcs_service.vehicles import VehicleRegistry, VehicleState
from planning_core.mission import LinkSpec, Mission

LinkFactory = Any  # (vehicle_id, link spec, clock, **kw) -> VehicleLink, like `make_link`


class Links:
    """The execution's links: ``links`` by (url, system id), ``current`` by vehicle id (the
    registry's), ``frames`` by vehicle id (the frame it was last flown in); ``runs`` is the
    execution's map of runs (read: a link flying another mission is busy)."""

    def __init__(self, config: ExecutionConfig, clock: Clock, registry: VehicleRegistry,
                 link_factory: LinkFactory, runs: dict[str, MissionRun]) -> None:
        self.config, self.clock, self.registry = config, clock, registry
        self.link_factory, self.runs = link_factory, runs
        self.links: dict[tuple[str, int], VehicleLink] = {}
        self.current: dict[str, VehicleLink] = {}
        self.frames: dict[str, VehicleFrame] = {}
        self._closing: set[asyncio.Future] = set()

    def link(self, vehicle_id: str, spec: LinkSpec) -> VehicleLink:
        """The link of `spec`'s endpoint, opened on first use, named `vehicle_id`."""
        key = (spec.url, spec.system_id)
        if key not in self.links:
            self.links[key] = self.link_factory(vehicle_id, spec, self.clock,
                                                gcs_system_id=self.config.mavlink_system_id,
                                                signing_secret=self.config.signing_secret)
        link = self.links[key]
        link.vehicle_id = vehicle_id
        old = self.current.get(vehicle_id)
        busy = {id(v.link) for r in self.runs.values() if not r.done for v in r.vehicles}
        if old is not None and old is not link and id(old) not in busy:
            # the vehicle id now names another endpoint: retire the old link
            for k, lk in list(self.links.items()):
                if lk is old:
                    del self.links[k]
            self._closing.add(asyncio.ensure_future(old.close()))
        if old is not link:  # forget what the previous endpoint reported under this id
            self.registry.update(VehicleState(vehicle_id))
        self.current[vehicle_id] = link
        return link

    def new_run(self, mission_id: str, mission: Mission, planned: set[str] | None,
                after: str) -> MissionRun:
        """The run of `mission`'s vehicles (each with its link); `planned`: the vehicle ids
        the plan has trajectories for (None: no plan, e.g. after a restart)."""
        busy = {id(v.link) for r in self.runs.values() if not r.done and r.mission_id !=
                mission_id for v in r.vehicles}
        vehicles = []
        for i, spec in enumerate(mission.vehicles):
            if spec.link is None:
                raise ServiceError(409, f"vehicle {spec.id} has no link; add "
                                   "{\"url\", \"system_id\", \"autopilot\"} to fly it",
                                   f"vehicles[{i}].link")
            if planned is not None and spec.id not in planned:
                raise ServiceError(409, f"the plan has no trajectory for {spec.id}",
                                   f"vehicles[{i}]")
            try:
                link = self.link(spec.id, spec.link)
            except ValueError as exc:
                raise ServiceError(422, str(exc), f"vehicles[{i}].link.url") from exc
            if id(link) in busy:
                raise ServiceError(409, f"vehicle {spec.id} is flying another mission",
                                   f"vehicles[{i}]")
            vehicles.append(VehicleRun(spec.id, link, spec))
        if not vehicles:
            raise ServiceError(409, "the mission has no vehicles to fly", "vehicles")
        return MissionRun(mission_id, mission, vehicles, after)

    async def connect_all(self, run: MissionRun, cfg: PilotConfig) -> None:
        """Every vehicle connected (ServiceError 409 naming the first that is not), then
        each vehicle's frame."""
        run.phase = "connecting"
        try:
            await asyncio.gather(*(pilot.connect(v, cfg) for v in run.vehicles))
        except AbortError as exc:
            raise ServiceError(409, f"cannot reach the fleet: {exc.message}", exc.field) \
                from None
        self.set_frames(run)

    def set_frames(self, run: MissionRun) -> None:
        """Each vehicle's frame: the mission's origin (else the first vehicle's EKF origin)
        against its own EKF origin, by its firmware's projection."""
        first = run.vehicles[0].link.telemetry.origin
        assert first is not None
        origin = run.origin or first
        for v in run.vehicles:
            off = self.config.vehicle_offsets_ned_m.get(v.id)
            if off is not None:
                v.frame = VehicleFrame((float(off[0]), float(off[1]), float(off[2])), origin)
            else:
                assert v.link.telemetry.origin is not None
                v.frame = v.link.flavour.frame(origin, v.link.telemetry.origin)
            self.frames[v.id] = v.frame  # the registry shows positions in the newest frame
            v.link.use_global_setpoints(origin if self.config.global_setpoints
                                        and run.origin is not None else None)

    async def close(self) -> None:
        """Close every link."""
        for link in self.links.values():
            await pilot.close_quietly(link)
        self.links.clear()
