"""The plant emulator node: quarter car, roads, sensors, actuator."""
