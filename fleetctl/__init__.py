"""fleetctl: field control for fleets of unmanned ground vehicles.

``fleetctl.core`` is the pure part (math, estimation, decision, messages); the
rest of this package wires it to transports, drivers and the SITL backend.
"""

__version__ = "0.1.0"
