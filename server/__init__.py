"""vitac.server: the on-robot daemon and its REST control API (FastAPI + uvicorn)."""
