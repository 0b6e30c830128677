"""Ground station for quadrotor flight experiments (Tube-MPC over mocap, PX4 offboard, MCAP logs).

Layout: ``core`` is pure (no sockets, no clocks, no globals; time is an argument), ``config``
loads and validates TOML into typed objects, ``edges`` are adapters (MCAP, zenoh, MAVLink,
viser), ``analysis`` turns logs into metrics and reports; the drivers put them together, one package
per role (``live``, ``sim``, ``mock``, ``bench``), and ``cli`` parses arguments and prints.
"""

from __future__ import annotations

__version__ = "0.1.0"
