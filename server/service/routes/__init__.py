"""The operator service's routers, one per resource (health, gliders, commands, streams, history)."""
