"""The daemon's moving parts: the runtime it opens (`runtime`), the bench and who owns
each bus (`bench`, `acquisition`), calibration sessions (`sessions`), worker processes
(`workers`), metrics and systemd notification.

Nothing here imports the HTTP layer; `icocal.api` translates requests into calls on
these objects.
"""
