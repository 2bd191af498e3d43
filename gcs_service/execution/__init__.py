"""Flying a certified mission: from where the fleet is, through the mission, to hold or home.

`MavlinkExecution` implements `ExecutionBackend`. Everything a vehicle is told to do is a
trajectory the service certified (`gcs_service.authority`, `planning_core.legs`) and reserved
in the airspace ledger (`gcs_service.airspace`) before the first command:

1. ``execute`` (answers only once the flight is certified and reserved, else 409 naming why,
   with nothing armed): open one link per vehicle and wait for heartbeat, position and EKF
   origin; frames (mission ENU → each vehicle's local NED: the mission ``origin`` and the
   vehicle's GPS_GLOBAL_ORIGIN with its firmware's projection; without an origin, the first
   vehicle's EKF origin; ``vehicle_offsets_ned_m`` overrides); the vehicles' positions; the
   *timeline* — take-off columns, the approach planned and deconflicted from where the vehicles
   are to the mission's starts, the mission — certified exactly; its claims checked against
   every active reservation: refused (naming the other mission and vehicle) or, with
   ``launch: "earliest"``, delayed to the earliest separated start; reserved.
2. In the background: at the launch time each vehicle climbs its certified column to its
   take-off point in the flavour's setpoint mode (`gcs_service.pilot`); at the reserved
   instant ``t0`` one loop streams every vehicle's timeline on absolute deadlines
   ``t0 + k / rate``; when the loop is late, the missed ticks are skipped (never burst) and
   the whole fleet's timeline pauses by as much beyond ``stall_grace_s`` (``stream_paused_s``;
   the vehicles coast a shorter stall on the velocity feed-forward), so no setpoint ever
   jumps ahead of a vehicle and makes it sprint to catch up.
3. After the mission, ``after``: "hold" (pilotless hold at the goal, the spot stays reserved),
   "land" (down its goal's column, which is checked first) or "return" (a planned, certified,
   reserved leg back to the take-off points, then land). `land` and `return_home` can also be
   called later, on a completed, aborted or interrupted mission.

Watchdogs (any → abort): no heartbeat for ``heartbeat_timeout_s``; a vehicle farther than
``max_tracking_error_m`` from its setpoint; a refused or unacknowledged command. Abort = stop
streaming and the flavour's pilotless hold where each vehicle is; its hold spot is reserved.
`recover` (at start) takes back every mission a dead service left ``executing``: links
reopened, every vehicle held where it is (spot reserved), the mission ``interrupted``.

The modules, one concept each:

- `config`    `ExecutionConfig` (the settable knobs from `settings.ExecutionSettings`, and the
              internal ones)
- `run`       `MissionRun`: a mission being flown, its state and `summary`
- `claims`    the run's ledger claims as pure functions (timelines, columns, hover spots,
              the earliest separated start)
- `ledger`    `Ledger`: the launch's check and reservation, re-booking, landing columns, holds
- `connect`   `Links`: one link per endpoint, a run's vehicles connected and framed
- `stream`    `Streamer`: the setpoint stream on absolute deadlines, tracking, the watchdog
- `flight`    `Flight`: take-off, timeline, ``after``; guarded, any failure → every vehicle
              holds
- `commands`  `Commands`: hold, land or return some vehicles on their own
- `recovery`  `Recovery`: resume a mission that is not flying, recover a dead service's
- `publish`   `Publisher`: status records, telemetry and setpoints to the outside
- `backend`   `MavlinkExecution`, the entry points wiring the above
"""

from gcs_service.execution.backend import MavlinkExecution
from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.run import MissionRun
from gcs_service.pilot import AbortError, VehicleRun
from gcs_service.setpoints import hold_setpoint

__all__ = ["AbortError", "ExecutionConfig", "MavlinkExecution", "MissionRun", "VehicleRun",
           "hold_setpoint"]
