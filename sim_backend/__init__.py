"""SITL backend: simulated vehicles, world and sensors, and emulators of the
hardware (autopilot over MAVLink, motor controllers over CAN).

The emulators never import ``drivers``: each side of a wire protocol is
written on its own so that a codec bug cannot hide behind shared code.
"""
