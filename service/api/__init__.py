"""HTTP API: FastAPI routers, schemas, auth and pages."""
