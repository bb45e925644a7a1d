"""The daemon's moving parts: workers, systemd notification, later acquisition and sessions.

Nothing here imports the web layer; the API holds references to these objects.
"""
