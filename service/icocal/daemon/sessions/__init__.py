"""Calibration sessions, as one feature: from "start" through collection and fits to stored results.

- `lifecycle`: `SessionManager`, the interface the API calls, and how a session moves
  through its states.
- `model`: the in-memory session, its devices and its event log.
- `collection`: the collection phase (segmenters in a worker process).
- `fits`: the fitting phase and the stored calibration records.
- `stored`: sessions this daemon no longer holds, rebuilt from the registry.
- `tracker`: the per-session segmenters hosted in the worker process.
"""
