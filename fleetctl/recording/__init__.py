"""Recording, replay and live view of a fleet (docs/recording.md).

:class:`~fleetctl.recording.recorder.Recorder` writes messages to sinks: an
MCAP file (:mod:`~fleetctl.recording.mcap_file`) and/or the Foxglove
WebSocket server (:mod:`~fleetctl.recording.live`).  What goes in comes from
a tap on the bus (:mod:`~fleetctl.recording.tap`), from the lockstep runner
(:mod:`~fleetctl.recording.sim_recorder`) and from a vehicle process
(:mod:`~fleetctl.recording.vehicle_recorder`).  Importing this package costs
nothing: ``mcap`` and ``foxglove`` are imported by the modules that use them.
"""
