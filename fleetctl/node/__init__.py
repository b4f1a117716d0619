"""The vehicle program: one per vehicle, whatever harness runs it.

:mod:`.vehicle` holds :class:`~fleetctl.node.vehicle.VehicleNode` (the core's
controller and brain wired to a transport and a driver); :mod:`.loop` the
fixed-rate loop that ticks it in real time.  ``fleetctl sim`` ticks the same
object on a virtual clock (:mod:`fleetctl.runner`).
"""
