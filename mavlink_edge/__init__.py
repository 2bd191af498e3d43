"""What the ground station (`gcs_service.links`) and the simulated autopilots (`sim_bridge`)
share at the MAVLink edge: MAVLink 2 signing (`mavlink_edge.signing`) and the heartbeat timing
(`mavlink_edge.heartbeat`: the 3 s loss threshold). It depends on pymavlink only, so neither side
imports the other.
"""
