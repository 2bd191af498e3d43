"""corridor-gcs as one system: the console command, the main job end to end, and the harness.

`planning_core` (the planner), `gcs_service` (the service) and `sim_bridge` (the simulator) do
not import one another upwards; what runs all three together lives here: `corridor_gcs.cli`
(the `corridor-gcs` command), `corridor_gcs.demo` (`make demo`) and `corridor_gcs.harness`
(what the demo, the end-to-end tests and the benchmarks share).
"""
