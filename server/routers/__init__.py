"""One router per resource of the REST API (FastAPI "bigger applications" layout)."""
