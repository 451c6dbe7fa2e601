"""The controller ECU node: Kalman filter and control laws."""
