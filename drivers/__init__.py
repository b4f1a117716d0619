"""Hardware drivers: implementations of the core's MotionDriver, PoseSource and
RangeSource interfaces (fleetctl.core.interfaces) over real wire protocols.

Each driver is registered by name under the ``fleetctl.drivers`` entry-point
group (see pyproject.toml and fleetctl.registry) and imported only when asked.
"""
