"""Sub-commands of the fleetctl CLI, one module each."""
