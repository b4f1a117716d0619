"""Transports that carry fleet messages between vehicle processes.

:mod:`.keys` names the topics (transport-agnostic); :mod:`.zenoh_bus` carries
bytes on them over Zenoh.  Nodes see only a ``publish(key, payload)`` callable
and payload callbacks, so a test or another transport can stand in.
"""
