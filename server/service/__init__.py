"""The operator service: the FastAPI app, its routes, the fleet view built from the bus, the change history and
the process settings. Meets the vehicles only on the bus; never imports ``server.vehicle``."""
