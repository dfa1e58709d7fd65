"""Everything that talks, in rooms (import contracts in pyproject.toml):

- ``schema``, ``bus``: the wire contract and the Zenoh session, used by every room;
- ``vehicle``: the runtime that steers a plant every 0.1 s and speaks on the bus;
- ``service``: the operator's FastAPI service, which meets the vehicles only on the bus;
- ``records``: what a dive or an experiment leaves on disk, and how it is read back;
- ``experiments``: the summaries, figures and report of the paper's experiments;
- ``cli``: one thin module per ``glider`` subcommand, the only room that sees all the others.
"""
