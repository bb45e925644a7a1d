"""Route modules; each exposes `router`. The app includes them under /v1."""
