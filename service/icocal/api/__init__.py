"""The HTTP layer: app factory, problem details, auth and routes under /v1.

Nothing outside this package imports it; it translates HTTP into calls on the
daemon's runtime objects. Import submodules directly (`icocal.api.app`); this
package itself stays free of FastAPI so that `icocal token` starts fast.
"""
