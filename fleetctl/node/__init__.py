"""Node programs of the distributed runtime: one process per vehicle.

A node only wires the core (controller, brain), a transport (``publish`` and
payload callbacks) and a driver (:class:`~fleetctl.core.interfaces.MotionDriver`
and :class:`~fleetctl.core.interfaces.PoseSource`).  Modules: :mod:`.follower`,
:mod:`.leader`, :mod:`.loop` (the fixed-rate loop that ticks a node).
"""
