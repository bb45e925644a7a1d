"""The HTTP layer: app factory, problem details, auth and routes under /v1.

`icocal serve` imports it (and `icocal token` its token hashing, `api.tokens`); it
translates HTTP into calls on the daemon's runtime objects (`icocal.daemon.runtime`),
and nothing in the daemon imports it.
Import submodules directly (`icocal.api.app`); this package itself stays free of
FastAPI so that `icocal token` starts fast.
"""
