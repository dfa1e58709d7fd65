"""The vehicle runtime: the deadline scheduler, the command desk, the plants behind the ``Plant`` protocol, and
the loop that steers them and publishes on the bus (``runtime``). Imports ``schema``, ``bus``, ``sim`` and
``control``; never the service or the records."""
