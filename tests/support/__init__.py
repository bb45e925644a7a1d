"""Helpers shared by test folders: a live uvicorn server and environment isolation."""
