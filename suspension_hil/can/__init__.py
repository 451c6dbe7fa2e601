"""The CAN link: codec (the only cantools importer), E2E, receive monitor, faults, transports, bus load."""
