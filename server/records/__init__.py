"""What a dive or an experiment leaves on disk and how it is read back: the telemetry CSV writer and reader and
the Rerun sink. Imports only ``schema`` and ``bus`` of the server's rooms."""
