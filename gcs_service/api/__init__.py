"""The HTTP API as routers, one per resource, on typed dependencies (`gcs_service.api.deps`).

`health` (liveness, readiness), `missions` (submit, list, read, delete), `execution` (execute,
land, return, abort), `vehicles` (the vehicle list and the event stream) and `pages` (the
dashboard, /docs and /redoc). `gcs_service.app.create_app` includes them.
"""
