"""Everything that talks: schemas, Zenoh bus, vehicle runtime, HTTP service, recorder, CLI."""
